#pragma once
// Reading a trainer's log.csv in tests.
#include <fstream>
#include <iterator>
#include <sstream>
#include <string>
#include <vector>

namespace evn::test {

inline std::string file_text(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

// log.csv without the columns that measure time (samples_per_s, the 4th, and wall_s, the last),
// so two runs of the same config compare equal.
inline std::string log_values(const std::string& p) {
  std::stringstream in(file_text(p)), out;
  std::string line;
  while (std::getline(in, line)) {
    std::stringstream ls(line);
    std::string c;
    std::vector<std::string> v;
    while (std::getline(ls, c, ',')) v.push_back(c);
    for (size_t i = 0; i + 1 < v.size(); ++i)
      if (i != 3) out << v[i] << ",";
    out << "\n";
  }
  return out.str();
}

}  // namespace evn::test
