#include "events/format_base.h"

#include <cstdio>

namespace evn::events::detail {

// Reads '%'-prefixed ASCII header lines; returns the byte offset of the binary data.
size_t read_percent_header(std::ifstream& f, const std::string& path, EventFileInfo& info) {
  size_t pos = 0;
  std::string line;
  for (;;) {
    const int c = f.peek();
    if (c != '%') break;
    if (!std::getline(f, line)) break;
    pos += line.size() + 1;
    if (line.size() > 4096) fail("events", path, ": header line at offset ", pos - line.size() - 1, " is too long");
    std::string body = line.substr(1);
    while (!body.empty() && (body.back() == '\r' || body.back() == ' ')) body.pop_back();
    while (!body.empty() && body.front() == ' ') body.erase(body.begin());
    const size_t sp = body.find(' ');
    const std::string key = sp == std::string::npos ? body : body.substr(0, sp);
    info.header[key] = sp == std::string::npos ? "" : body.substr(sp + 1);
    if (key == "end") break;
  }
  f.clear();
  f.seekg(static_cast<std::streamoff>(pos));
  return pos;
}

void geometry_from_header(EventFileInfo& info) {
  auto it = info.header.find("geometry");
  if (it != info.header.end()) {
    int w = 0, h = 0;
    if (std::sscanf(it->second.c_str(), "%dx%d", &w, &h) == 2 && w > 0 && h > 0 && w <= 65535 && h <= 65535) {
      info.width = w;
      info.height = h;
      info.geometry_source = "header";
      return;
    }
    fail("events", info.path, ": header '% geometry ", it->second, "' is not WxH");
  }
  // Older recordings name the sensor only through the plugin.
  it = info.header.find("plugin_name");
  if (it != info.header.end()) {
    const std::string& pl = it->second;
    if (pl.find("gen41") != std::string::npos || pl.find("imx636") != std::string::npos) {
      info.width = 1280;
      info.height = 720;
    } else if (pl.find("gen31") != std::string::npos || pl.find("gen3") != std::string::npos) {
      info.width = 640;
      info.height = 480;
    } else if (pl.find("imx8") != std::string::npos) {
      info.width = 320;
      info.height = 320;
    }
    if (info.width) info.geometry_source = "plugin";
  }
}

int8_t polarity(int64_t v, const std::string& path, int64_t i) {
  if (v == 1) return 1;
  if (v == 0 || v == -1) return -1;
  fail("events", path, ": event ", i, " has polarity ", v, ", expected 0/1 or -1/+1");
}

}  // namespace evn::events::detail
