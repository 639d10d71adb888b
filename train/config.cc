#include "train/config.h"

#include <fstream>
#include <sstream>

#include "core/error.h"
#include "core/file_io.h"

namespace evn::train {

using json = nlohmann::ordered_json;

namespace {

const char* type_name(const json& j) {
  if (j.is_object()) return "an object";
  if (j.is_array()) return "an array";
  if (j.is_string()) return "a string";
  if (j.is_boolean()) return "true or false";
  if (j.is_number()) return "a number";
  return "null";
}

bool same_kind(const json& a, const json& b) {
  if (a.is_number() && b.is_number()) return true;  // integers are checked to be whole where they are read
  return a.type() == b.type();
}

void merge(json& out, const json& user, const std::string& path, const std::string& source) {
  if (!user.is_object()) fail("config", source, ": ", path.empty() ? "the config" : "'" + path + "'", " must be an object, got ", type_name(user));
  for (const auto& [k, v] : user.items()) {
    const std::string key = path.empty() ? k : path + "." + k;
    if (!out.contains(k)) {
      std::string known;
      for (const auto& [dk, dv] : out.items()) known += (known.empty() ? "" : ", ") + dk;
      fail("config", source, ": unknown key '", key, "' (known here: ", known, ")");
    }
    json& d = out[k];
    if (d.is_object()) {
      merge(d, v, key, source);
      continue;
    }
    if (!same_kind(d, v)) fail("config", source, ": '", key, "' must be ", type_name(d), ", got ", v.dump());
    if (d.is_number_integer() && v.is_number_float() && v.get<double>() != static_cast<double>(v.get<int64_t>()))
      fail("config", source, ": '", key, "' must be a whole number, got ", v.dump());
    d = d.is_number_integer() ? json(v.get<int64_t>()) : v;
  }
}

void diff(const json& a, const json& b, const std::string& path, std::vector<std::string>& out) {
  if (a.is_object() && b.is_object()) {
    for (const auto& [k, v] : a.items()) {
      const std::string key = path.empty() ? k : path + "." + k;
      if (!b.contains(k)) out.push_back(key);
      else diff(v, b[k], key, out);
    }
    for (const auto& [k, v] : b.items())
      if (!a.contains(k)) out.push_back(path.empty() ? k : path + "." + k);
    return;
  }
  if (a != b) out.push_back(path);
}

}  // namespace

json merge_config(const json& defaults, const json& user, const std::string& source) {
  json out = defaults;
  merge(out, user, "", source);
  return out;
}

json read_json_file(const std::string& path) {
  const std::vector<char> b = read_file(path);
  try {
    return json::parse(b.begin(), b.end());
  } catch (const std::exception& e) {
    fail("config", path, ": not valid JSON (", e.what(), ")");
  }
}

std::vector<std::string> config_differences(const json& a, const json& b) {
  std::vector<std::string> out;
  diff(a, b, "", out);
  return out;
}

}  // namespace evn::train
