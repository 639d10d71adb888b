// Event Camera Dataset text (t seconds, x, y, p 0/1 per line).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "core/error.h"
#include "core/file_io.h"
#include "events/format_base.h"
#include "events/formats.h"
#include "events/readers.h"
#include <sstream>

namespace evn::events {
namespace {
using namespace detail;

class TextReader : public MemoryReader {
 public:
  explicit TextReader(const std::string& path) {
    info_.path = path;
    info_.format = "text";
    std::ifstream f(path);
    if (!f) fail("events", path, ": cannot open");
    std::string line;
    int64_t ln = 0;
    while (std::getline(f, line)) {
      ++ln;
      if (line.empty() || line[0] == '#') continue;
      std::istringstream is(line);
      double t, x, y;
      int p;
      if (!(is >> t >> x >> y >> p))
        fail("events", path, ": line ", ln, " '", line, "' is not 't x y p' (t seconds, p 0/1)");
      if (x < 0 || y < 0 || x > 65535 || y > 65535 || x != std::floor(x) || y != std::floor(y))
        fail("events", path, ": line ", ln, " has coordinates (", x, ", ", y, ")");
      const int64_t tu = static_cast<int64_t>(std::llround(t * 1e6));
      if (!ev_.empty() && tu < ev_.t.back())
        fail("events", path, ": time goes backwards at line ", ln, ": ", t, " s");
      ev_.push(static_cast<uint16_t>(x), static_cast<uint16_t>(y), tu, polarity(p, path, ln));
    }
  }
};

}  // namespace

std::unique_ptr<EventReader> open_text(const std::string& path) { return std::make_unique<TextReader>(path); }

}  // namespace evn::events
