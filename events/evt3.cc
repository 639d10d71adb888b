// Prophesee RAW EVT 3.0: reader (with the TIME_HIGH seek index) and writer.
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

// EVT 3.0: LE u16 words, stateful. t = wraps << 24 | TIME_HIGH << 12 | TIME_LOW (the Prophesee
// convention: TIME_HIGH wraps are counted, TIME_LOW wraps are not).
class Evt3Reader : public BlockReader {
 public:
  explicit Evt3Reader(const std::string& path) {
    open(path);
    info_.format = "evt3";
    file_offset_ = data_start_ = read_percent_header(f_, path, info_);
    geometry_from_header(info_);
  }
  // EVT3's TIME_HIGH wraps every 16.8 s, so a binary search cannot tell periods apart. The first
  // seek scans the TIME_HIGH words once (a tight loop, far cheaper than decoding), counting wraps
  // exactly as the decoder does, and keeps one entry per 65 ms. Decoding restarts on a TIME_HIGH
  // word at least two periods (8.2 ms) before t: the row (ADDR_Y) and TIME_LOW state is rebuilt by
  // the words that follow, and any event decoded before that is earlier than t and filtered out.
  bool seek(int64_t t) override {
    if (!indexed_) build_index();
    uint64_t k = 0;
    int64_t wrap = 0;
    bool at_th = false;
    for (const IndexEntry& e : index_) {
      if (e.time > t - 2 * 4096) break;
      k = e.word;
      wrap = e.wrap;
      at_th = true;
    }
    reposition(data_start_ + 2 * k);
    wrap_ = at_th ? wrap : 0;
    th_ = tl_ = y_ = base_x_ = 0;
    pol_ = 1;
    have_th_ = false;
    return true;
  }
  bool read(EventStream& out, size_t max_events) override {
    const size_t start = out.size();
    while (out.size() - start < max_events) {
      if (!fill(2)) {
        if (len_ - pos_) fail("events", info_.path, ": truncated word at offset ", file_offset_ + pos_);
        return false;
      }
      // One buffer of words per pass; a vector word emits up to 12 events, so stop 12 short.
      const size_t room = max_events - (out.size() - start);
      const size_t words = std::min((len_ - pos_) / 2, room >= 12 ? room / 12 + 1 : size_t{1});
      const uint8_t* base = buf_.data() + pos_;
      // Decoder state in locals (registers) for the loop; written back after it.
      int64_t th = th_, tl = tl_, wrap = wrap_, yy = y_, bx = base_x_, last = last_t_;
      int8_t pol = pol_;
      bool have = have_th_;
      const int64_t W = info_.width ? info_.width : 65536, H = info_.height ? info_.height : 65536;
      // Events go to scratch arrays first. ADDR_Y / ADDR_X (over 80% of the words) are handled
      // without data-dependent branches: every such word writes a candidate event and the count
      // advances only for valid ADDR_X words.
      if (scratch_cap_ < words * 12 + 1) {
        scratch_cap_ = words * 12 + 1;
        sx_.reset(new uint16_t[scratch_cap_]);
        sy_.reset(new uint16_t[scratch_cap_]);
        st_.reset(new int64_t[scratch_cap_]);
        sp_.reset(new int8_t[scratch_cap_]);
      }
      uint16_t* ox = sx_.get();
      uint16_t* oy = sy_.get();
      int64_t* ot = st_.get();
      int8_t* op = sp_.get();
      size_t cnt = 0;
      int64_t t = have ? wrap + (th << 12) + tl : 0;
      bool clamped = false;
      auto retime = [&] {
        const int64_t nt = wrap + (th << 12) + tl;
        clamped = nt < last;
        t = clamped ? last : nt;
      };
      uint64_t oob = 0, nclamped = 0, before = 0;
      for (size_t k = 0; k < words; ++k) {
        uint16_t w;
        std::memcpy(&w, base + 2 * k, 2);
        const unsigned type = w >> 12;
        if (type <= 2 && type != 1) {
          const bool is_x = type == 2;
          const int64_t v = w & 0x7FF;
          yy = is_x ? yy : v;
          const bool ok = is_x && have && v < W && yy < H;
          ox[cnt] = static_cast<uint16_t>(v);
          oy[cnt] = static_cast<uint16_t>(yy);
          ot[cnt] = t;
          op[cnt] = (w >> 11) & 1 ? 1 : -1;
          cnt += ok;
          oob += is_x && have && !ok;
          nclamped += ok && clamped;
          before += is_x && !have;
          last = ok ? t : last;
          continue;
        }
        switch (type) {
          case 0x3:
            bx = w & 0x7FF;
            pol = (w >> 11) & 1 ? 1 : -1;
            break;
          case 0x4:
          case 0x5: {
            const int bits = type == 0x4 ? 12 : 8;
            const uint32_t mask = w & ((1u << bits) - 1);
            if (have) {
              for (uint32_t m = mask; m; m &= m - 1) {
                const int64_t x = bx + __builtin_ctz(m);
                if (x >= W || yy >= H) {
                  ++oob;
                  continue;
                }
                ox[cnt] = static_cast<uint16_t>(x);
                oy[cnt] = static_cast<uint16_t>(yy);
                ot[cnt] = t;
                op[cnt] = pol;
                nclamped += clamped;
                last = t;
                ++cnt;
              }
            } else if (mask) {
              ++before;
            }
            bx += bits;
            break;
          }
          case 0x6:
            tl = w & 0xFFF;
            if (have) retime();
            break;
          case 0x8: {
            const int64_t h = w & 0xFFF;
            if (have && h < th && th - h > 0x800) wrap += int64_t{1} << 24;  // 24-bit wrap
            th = h;
            have = true;
            ++stats_.time_high;
            retime();
            break;
          }
          case 0x7:
          case 0xA:
          case 0xE:
          case 0xF: ++stats_.skipped_other; break;
          default: ++stats_.unknown; break;
        }
      }
      stats_.out_of_bounds += oob;
      stats_.time_clamped += nclamped;
      stats_.before_time_base += before;
      out.x.insert(out.x.end(), ox, ox + cnt);
      out.y.insert(out.y.end(), oy, oy + cnt);
      out.t.insert(out.t.end(), ot, ot + cnt);
      out.p.insert(out.p.end(), op, op + cnt);
      th_ = th;
      tl_ = tl;
      wrap_ = wrap;
      y_ = yy;
      base_x_ = bx;
      last_t_ = last;
      pol_ = pol;
      have_th_ = have;
      pos_ += 2 * words;
      stats_.words += words;
    }
    return true;
  }

 private:
  int64_t th_ = 0, tl_ = 0, wrap_ = 0, y_ = 0, base_x_ = 0;
  int8_t pol_ = 1;
  bool have_th_ = false;
  struct IndexEntry {
    uint64_t word;       // word index of a TIME_HIGH word in the data
    int64_t wrap, time;  // the decoder's wrap offset there, and wrap + TIME_HIGH << 12
  };
  std::vector<IndexEntry> index_;
  bool indexed_ = false;
  void build_index() {
    constexpr size_t kBlock = 1 << 19;
    const uint64_t nw = data_words(2);
    int64_t th = 0, wrap = 0, last_bucket = INT64_MIN;
    bool have = false;
    for (uint64_t at = 0; at < nw; at += kBlock) {
      const auto w = peek_words<uint16_t>(at, static_cast<size_t>(std::min<uint64_t>(kBlock, nw - at)));
      for (size_t j = 0; j < w.size(); ++j) {
        if (w[j] >> 12 != 0x8) continue;
        const int64_t h = w[j] & 0xFFF;
        if (have && h < th && th - h > 0x800) wrap += int64_t{1} << 24;
        th = h;
        have = true;
        const int64_t time = wrap + (th << 12);
        if (time >> 16 != last_bucket) {
          index_.push_back({at + j, wrap, time});
          last_bucket = time >> 16;
        }
      }
      if (w.empty()) break;
    }
    indexed_ = true;
  }
  size_t scratch_cap_ = 0;
  std::unique_ptr<uint16_t[]> sx_, sy_;
  std::unique_ptr<int64_t[]> st_;
  std::unique_ptr<int8_t[]> sp_;
};

}  // namespace

std::unique_ptr<EventReader> open_evt3(const std::string& path) { return std::make_unique<Evt3Reader>(path); }

void write_evt3(const std::string& path, const EventStream& ev) {
  ev.check(path);
  if (!ev.width || ev.width > 2048 || ev.height > 2048)
    fail("write_evt3", path, ": EVT 3.0 needs a known geometry up to 2048x2048, got ", ev.width, "x", ev.height);
  if (!ev.empty() && (ev.t.front() < 0 || ev.t.front() > (int64_t{1} << 40)))
    fail("write_evt3", path, ": first timestamp ", ev.t.front(),
         " us is outside [0, 2^40]: EVT 3.0 counts time from 0; subtract an offset first");
  std::string out = "% evt 3.0\n% format EVT3;height=" + std::to_string(ev.height) + ";width=" + std::to_string(ev.width) +
                    "\n% geometry " + std::to_string(ev.width) + "x" + std::to_string(ev.height) +
                    "\n% integrator_name EvNexus\n% end\n";
  std::vector<uint16_t> words;
  words.reserve(ev.size() * 2 + 16);
  // TIME_HIGH steps of at most 0x7FF periods, so the reader's wrap counting (a drop of more than
  // 0x800) sees every 24-bit wrap, even across long gaps.
  int64_t th = -1, tl = -1, y = -1;
  for (size_t i = 0; i < ev.size(); ++i) {
    const int64_t h = ev.t[i] >> 12;
    if (h != th) {
      int64_t cur = th;
      if (cur < 0) {  // the reader's time base starts at the first TIME_HIGH: climb from 0
        cur = 0;
        words.push_back(0x8000);
      }
      while (cur != h) {
        cur = std::min(h, cur + 0x7FF);
        words.push_back(static_cast<uint16_t>(0x8000 | (cur & 0xFFF)));
      }
      th = h;
      tl = -1;
    }
    if ((ev.t[i] & 0xFFF) != tl) {
      tl = ev.t[i] & 0xFFF;
      words.push_back(static_cast<uint16_t>(0x6000 | tl));
    }
    if (ev.y[i] != y) {
      y = ev.y[i];
      words.push_back(static_cast<uint16_t>(y));
    }
    words.push_back(static_cast<uint16_t>(0x2000 | (ev.p[i] > 0 ? 0x800 : 0) | ev.x[i]));
  }
  const size_t hb = out.size();
  out.resize(hb + 2 * words.size());
  if (!words.empty()) std::memcpy(&out[hb], words.data(), 2 * words.size());
  write_file_atomic(path, out.data(), out.size());
}

}  // namespace evn::events
