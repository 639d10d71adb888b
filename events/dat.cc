// Prophesee DAT (CD events).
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

// DAT: '%' header, u8 event type (0 = CD), u8 event size (8), then u32 t, u32 x|y<<14|p<<28.
class DatReader : public BlockReader {
 public:
  explicit DatReader(const std::string& path) {
    open(path);
    info_.format = "dat";
    file_offset_ = read_percent_header(f_, path, info_);
    geometry_from_header(info_);
    if (info_.header.count("Width") && info_.header.count("Height")) {
      const int w = std::atoi(info_.header["Width"].c_str()), h = std::atoi(info_.header["Height"].c_str());
      if (w <= 0 || h <= 0 || w > 65535 || h > 65535)
        fail("events", path, ": header Width/Height '", info_.header["Width"], "' x '", info_.header["Height"], "' invalid");
      info_.width = w;
      info_.height = h;
      info_.geometry_source = "header";
    }
    if (!fill(2)) fail("events", path, ": truncated after the header at offset ", file_offset_);
    const int type = buf_[pos_], size = buf_[pos_ + 1];
    if (type != 0 || size != 8)
      fail("events", path, ": event type ", type, " size ", size, " at offset ", file_offset_ + pos_,
           ", expected CD events (type 0) of 8 bytes");
    pos_ += 2;
  }
  bool read(EventStream& out, size_t max_events) override {
    const size_t start = out.size();
    while (out.size() - start < max_events) {
      if (!fill(8)) {
        if (len_ - pos_) fail("events", path_trunc(), ": truncated record at offset ", file_offset_ + pos_);
        return false;
      }
      uint32_t tw, d;
      std::memcpy(&tw, buf_.data() + pos_, 4);
      std::memcpy(&d, buf_.data() + pos_ + 4, 4);
      pos_ += 8;
      ++stats_.words;
      int64_t t = static_cast<int64_t>(tw) + wrap_;
      if (prev_ >= 0 && t < prev_ && prev_ - t > (int64_t{1} << 31)) {  // 32-bit overflow
        wrap_ += int64_t{1} << 32;
        t += int64_t{1} << 32;
      }
      prev_ = t;
      const int p = static_cast<int>(d >> 28);
      if (p > 1) {
        ++stats_.unknown;
        continue;
      }
      emit(out, d & 0x3FFF, (d >> 14) & 0x3FFF, t, p ? 1 : -1);
    }
    return true;
  }

 private:
  const std::string& path_trunc() const { return info_.path; }
  int64_t wrap_ = 0, prev_ = -1;
};

}  // namespace

std::unique_ptr<EventReader> open_dat(const std::string& path) { return std::make_unique<DatReader>(path); }

}  // namespace evn::events
