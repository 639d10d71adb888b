// AEDAT 2.0 (jAER DAVIS records).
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

namespace evn::events {
namespace {
using namespace detail;

// AEDAT 2.0 (jAER): '#' header lines, then big-endian records (u32 address, u32 t us). DAVIS DVS
// events have bits 31 and 10 clear: y = bits 22-30, x = bits 12-21, polarity = bit 11 (1 = ON);
// y counts from the bottom, so it is flipped. Other records (APS, IMU, special) are skipped.
class Aedat2Reader : public MemoryReader {
 public:
  explicit Aedat2Reader(const std::string& path) {
    info_.path = path;
    info_.format = "aedat2";
    std::ifstream f(path, std::ios::binary);
    if (!f) fail("events", path, ": cannot open");
    std::string line, hdr;
    size_t pos = 0;
    while (f.peek() == '#' && std::getline(f, line)) {
      pos += line.size() + 1;
      hdr += line + "\n";
    }
    if (hdr.rfind("#!AER-DAT2", 0) != 0) fail("events", path, ": bad magic, expected '#!AER-DAT2.0'");
    f.clear();
    f.seekg(static_cast<std::streamoff>(pos));
    std::vector<uint8_t> body((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    if (body.size() % 8) fail("events", path, ": truncated record at offset ", pos + body.size() / 8 * 8);
    if (hdr.find("DAVIS346") != std::string::npos) { info_.width = 346; info_.height = 260; }
    else if (hdr.find("DAVIS240") != std::string::npos || hdr.find("DAVIS-240") != std::string::npos) { info_.width = 240; info_.height = 180; }
    else if (hdr.find("DVS128") != std::string::npos) { info_.width = 128; info_.height = 128; }
    if (info_.width) info_.geometry_source = "header";
    struct Raw { uint32_t x, y, t; int8_t p; };
    std::vector<Raw> raw;
    int64_t wrap = 0, prev = -1;
    uint32_t maxy = 0, maxx = 0;
    for (size_t k = 0; k < body.size(); k += 8) {
      const uint32_t a = (uint32_t(body[k]) << 24) | (uint32_t(body[k + 1]) << 16) | (uint32_t(body[k + 2]) << 8) | body[k + 3];
      const uint32_t t = (uint32_t(body[k + 4]) << 24) | (uint32_t(body[k + 5]) << 16) | (uint32_t(body[k + 6]) << 8) | body[k + 7];
      ++stats_.words;
      if ((a >> 31) & 1 || (a >> 10) & 1) { ++stats_.skipped_other; continue; }
      int64_t tt = static_cast<int64_t>(t) + wrap;
      if (prev >= 0 && tt < prev && prev - tt > (int64_t{1} << 31)) { wrap += int64_t{1} << 32; tt += int64_t{1} << 32; }
      prev = tt;
      Raw r{(a >> 12) & 0x3FF, (a >> 22) & 0x1FF, 0, static_cast<int8_t>((a >> 11) & 1 ? 1 : -1)};
      maxx = std::max(maxx, r.x);
      maxy = std::max(maxy, r.y);
      raw.push_back(r);
      times_.push_back(tt);
    }
    if (!info_.width && !raw.empty()) {
      info_.width = static_cast<int>(maxx) + 1;
      info_.height = static_cast<int>(maxy) + 1;
      info_.geometry_source = "data";
    }
    int64_t last = INT64_MIN;
    for (size_t i = 0; i < raw.size(); ++i) {
      if (raw[i].x >= static_cast<uint32_t>(info_.width) || raw[i].y >= static_cast<uint32_t>(info_.height)) { ++stats_.out_of_bounds; continue; }
      int64_t t = times_[i];
      if (t < last) { ++stats_.time_clamped; t = last; }
      last = t;
      ev_.push(static_cast<uint16_t>(raw[i].x), static_cast<uint16_t>(info_.height - 1 - raw[i].y), t, raw[i].p);
    }
    times_.clear();
  }

 private:
  std::vector<int64_t> times_;
};

}  // namespace

std::unique_ptr<EventReader> open_aedat2(const std::string& path) { return std::make_unique<Aedat2Reader>(path); }

}  // namespace evn::events
