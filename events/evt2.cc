// Prophesee RAW EVT 2.0: reader and writer.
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

// EVT 2.0: LE u32 words; t = time_high << 6 | ts_low, time_high wraps at 28 bits.
class Evt2Reader : public BlockReader {
 public:
  explicit Evt2Reader(const std::string& path) {
    open(path);
    info_.format = "evt2";
    file_offset_ = data_start_ = read_percent_header(f_, path, info_);
    geometry_from_header(info_);
  }
  // Binary search over the file for a TIME_HIGH word (every word names its type in its top nibble,
  // so any aligned word is a valid place to look). Needs monotone TIME_HIGH values, i.e. a recording
  // shorter than the 28-bit wrap (4.77 h); otherwise returns false and the caller decodes from the
  // start.
  bool seek(int64_t t) override {
    constexpr size_t kProbe = 1 << 14;
    const uint64_t nw = data_words(4);
    // First TIME_HIGH at or after word k, below word `end`: {index, value}, or index = end.
    auto probe = [&](uint64_t k, uint64_t end) -> std::pair<uint64_t, int64_t> {
      for (uint64_t at = k; at < end; at += kProbe) {
        const auto w = peek_words<uint32_t>(at, static_cast<size_t>(std::min<uint64_t>(kProbe, end - at)));
        for (size_t j = 0; j < w.size(); ++j)
          if (w[j] >> 28 == 0x8) return {at + j, w[j] & 0x0FFFFFFF};
        if (w.empty()) break;
      }
      return {end, 0};
    };
    const auto [first_k, first_th] = probe(0, nw);
    if (first_k == nw) return false;
    int64_t last_th = first_th;
    for (uint64_t at = nw; at > first_k;) {  // the last TIME_HIGH, scanning back from the end
      const uint64_t from = at > kProbe ? std::max(first_k, at - kProbe) : first_k;
      const auto w = peek_words<uint32_t>(from, static_cast<size_t>(at - from));
      bool found = false;
      for (size_t j = w.size(); j-- > 0;)
        if (w[j] >> 28 == 0x8) {
          last_th = w[j] & 0x0FFFFFFF;
          found = true;
          break;
        }
      if (found) break;
      at = from;
    }
    if (last_th < first_th) return false;  // wrapped
    const int64_t target = t >> 6;          // events with t' >= t have TIME_HIGH >= target
    uint64_t lo = first_k, hi = nw;          // lo: a TIME_HIGH word with a value < target (or the first)
    if (first_th < target) {
      while (hi - lo > kProbe) {
        const auto [k, th] = probe(lo + (hi - lo) / 2, hi);
        if (k < hi && th < target) lo = k;
        else hi = lo + (hi - lo) / 2;
      }
    }
    // Decoding restarts on the TIME_HIGH word itself, which sets the time base.
    reposition(data_start_ + 4 * lo);
    th_ = wrap_ = 0;
    have_th_ = false;
    return true;
  }
  bool read(EventStream& out, size_t max_events) override {
    const size_t start = out.size();
    while (out.size() - start < max_events) {
      if (!fill(4)) {
        if (len_ - pos_) fail("events", info_.path, ": truncated word at offset ", file_offset_ + pos_, " (", len_ - pos_, " trailing bytes)");
        return false;
      }
      // Decode every whole word in the buffer (bounded by max_events) without refilling.
      const size_t words = std::min((len_ - pos_) / 4, max_events - (out.size() - start));
      const uint8_t* base = buf_.data() + pos_;
      for (size_t k = 0; k < words; ++k) {
        uint32_t w;
        std::memcpy(&w, base + 4 * k, 4);
        switch (w >> 28) {
          case 0x0:
          case 0x1: {
            if (!have_th_) {
              ++stats_.before_time_base;
              break;
            }
            const int64_t t = (th_ << 6) | ((w >> 22) & 0x3F);
            emit(out, (w >> 11) & 0x7FF, w & 0x7FF, t, (w >> 28) ? 1 : -1);
            break;
          }
          case 0x8: {
            const int64_t th = w & 0x0FFFFFFF;
            if (have_th_ && th + wrap_ < th_ && th_ - (th + wrap_) > (int64_t{1} << 27)) wrap_ += int64_t{1} << 28;
            th_ = th + wrap_;
            have_th_ = true;
            ++stats_.time_high;
            break;
          }
          case 0xA:
          case 0xE:
          case 0xF: ++stats_.skipped_other; break;
          default: ++stats_.unknown; break;
        }
      }
      pos_ += 4 * words;
      stats_.words += words;
    }
    return true;
  }

 private:
  int64_t th_ = 0, wrap_ = 0;
  bool have_th_ = false;
};

}  // namespace

std::unique_ptr<EventReader> open_evt2(const std::string& path) { return std::make_unique<Evt2Reader>(path); }

void write_evt2(const std::string& path, const EventStream& ev) {
  ev.check(path);
  if (!ev.width || ev.width > 2048 || ev.height > 2048)
    fail("write_evt2", path, ": EVT 2.0 needs a known geometry up to 2048x2048, got ", ev.width, "x", ev.height);
  if (!ev.empty() && ev.t.front() < 0) fail("write_evt2", path, ": negative timestamp ", ev.t.front());
  std::string out = "% evt 2.0\n% format EVT2\n% geometry " + std::to_string(ev.width) + "x" +
                    std::to_string(ev.height) + "\n% integrator_name EvNexus\n% end\n";
  std::vector<uint32_t> words;
  words.reserve(ev.size() + ev.size() / 16 + 1);
  int64_t th = -1;
  for (size_t i = 0; i < ev.size(); ++i) {
    const int64_t h = ev.t[i] >> 6;
    if (h != th) {
      words.push_back((0x8u << 28) | static_cast<uint32_t>(h & 0x0FFFFFFF));
      th = h;
    }
    words.push_back((static_cast<uint32_t>(ev.p[i] > 0) << 28) | (static_cast<uint32_t>(ev.t[i] & 0x3F) << 22) |
                    (static_cast<uint32_t>(ev.x[i]) << 11) | ev.y[i]);
  }
  const size_t hb = out.size();
  out.resize(hb + 4 * words.size());
  if (!words.empty()) std::memcpy(&out[hb], words.data(), 4 * words.size());
  write_file_atomic(path, out.data(), out.size());
}

}  // namespace evn::events
