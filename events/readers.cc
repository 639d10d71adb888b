#include "events/readers.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <set>
#include <fstream>
#include <iterator>
#include <zlib.h>
#include <sstream>

#include "core/error.h"
#include "core/file_io.h"
#include "core/npy.h"
#include "core/zip.h"
#include "events/aedat4.h"
#include "events/hdf5_events.h"

namespace evn::events {
namespace {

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

// Base for binary formats read in blocks.
class BlockReader : public EventReader {
 protected:
  std::ifstream f_;
  std::vector<uint8_t> buf_;
  size_t pos_ = 0, len_ = 0;
  uint64_t file_offset_ = 0;  // offset of buf_[0] in the file
  int64_t last_t_ = INT64_MIN;

  uint64_t data_start_ = 0, file_size_ = 0;  // set by the subclass after the header

  void open(const std::string& path) {
    f_.open(path, std::ios::binary);
    if (!f_) fail("events", path, ": cannot open");
    info_.path = path;
    std::error_code ec;
    file_size_ = std::filesystem::file_size(path, ec);
  }
  // Restarts buffered reading at byte `off` of the file.
  void reposition(uint64_t off) {
    f_.clear();
    f_.seekg(static_cast<std::streamoff>(off));
    pos_ = len_ = 0;
    file_offset_ = off;
    last_t_ = INT64_MIN;
    stats_ = DecodeStats();
  }
  // Reads up to n words of `size` bytes at word index k of the data (after the header), unbuffered.
  template <class Word>
  std::vector<Word> peek_words(uint64_t k, size_t n) {
    std::vector<Word> w(n);
    std::ifstream g(info_.path, std::ios::binary);
    g.seekg(static_cast<std::streamoff>(data_start_ + k * sizeof(Word)));
    g.read(reinterpret_cast<char*>(w.data()), static_cast<std::streamsize>(n * sizeof(Word)));
    w.resize(static_cast<size_t>(g.gcount()) / sizeof(Word));
    return w;
  }
  uint64_t data_words(size_t word_size) const {
    return file_size_ > data_start_ ? (file_size_ - data_start_) / word_size : 0;
  }
  // Ensures at least n bytes are buffered; returns false at the end of the file.
  bool fill(size_t n) {
    if (len_ - pos_ >= n) return true;
    std::memmove(buf_.data(), buf_.data() + pos_, len_ - pos_);
    file_offset_ += pos_;
    len_ -= pos_;
    pos_ = 0;
    if (buf_.size() < (1u << 20)) buf_.resize(1u << 20);
    f_.read(reinterpret_cast<char*>(buf_.data() + len_), static_cast<std::streamsize>(buf_.size() - len_));
    len_ += static_cast<size_t>(f_.gcount());
    return len_ - pos_ >= n;
  }
  void emit(EventStream& out, int64_t x, int64_t y, int64_t t, int8_t p) {
    if (x < 0 || y < 0 || (info_.width && (x >= info_.width || y >= info_.height)) || x > 65535 || y > 65535) {
      ++stats_.out_of_bounds;
      return;
    }
    if (t < last_t_) {
      ++stats_.time_clamped;
      t = last_t_;
    }
    last_t_ = t;
    out.push(static_cast<uint16_t>(x), static_cast<uint16_t>(y), t, p);
  }
};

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

// Whole-file formats (npy, text) decode once and hand out chunks.
class MemoryReader : public EventReader {
 public:
  bool read(EventStream& out, size_t max_events) override {
    const size_t n = std::min(max_events, ev_.size() - next_);
    if (out.empty() && next_ == 0 && n == ev_.size() && n > 0) {  // the whole file at once: hand it over
      out.x = std::move(ev_.x);
      out.y = std::move(ev_.y);
      out.t = std::move(ev_.t);
      out.p = std::move(ev_.p);
      ev_ = EventStream();  // exhausted: the next read() returns false
      next_ = 0;
      return true;
    }
    out.append(ev_.slice_index(next_, next_ + n));
    next_ += n;
    return next_ < ev_.size() || n > 0;
  }

 protected:
  EventStream ev_;
  size_t next_ = 0;
};

int8_t polarity(int64_t v, const std::string& path, int64_t i) {
  if (v == 1) return 1;
  if (v == 0 || v == -1) return -1;
  fail("events", path, ": event ", i, " has polarity ", v, ", expected 0/1 or -1/+1");
}

class NpyReader : public MemoryReader {
 public:
  explicit NpyReader(const std::string& path) : NpyReader(path, npy_load(path)) {}
  NpyReader(const std::string& path, const NpyArray& a) {
    info_.path = path;
    info_.format = "npy";
    const int64_t n = a.shape.empty() ? 0 : a.shape[0];
    auto want = [&](std::initializer_list<const char*> names) -> const NpyField* {
      for (const char* nm : names)
        if (const NpyField* f = a.field(nm)) return f;
      fail("events", path, ": structured array lacks a field named ", *names.begin(), " (fields: ", field_list(a), ")");
    };
    ev_.reserve(static_cast<size_t>(n));
    if (!a.fields.empty()) {
      const NpyField *ft = want({"t", "ts", "timestamp"}), *fx = want({"x"}), *fy = want({"y"}),
                     *fp = want({"p", "pol", "polarity"});
      const bool seconds = ft->type[1] == 'f';
      if (!seconds && integer_columns(a, n, ft, fx, fy, fp)) return;
      for (int64_t i = 0; i < n; ++i)
        push_checked(seconds ? static_cast<int64_t>(std::llround(a.get_double(i, ft) * 1e6)) : a.get_int(i, ft),
                     a.get_double(i, fx), a.get_double(i, fy), polarity(a.get_int(i, fp), path, i), i);
    } else {
      if (a.shape.size() != 2 || a.shape[1] != 4)
        fail("events", path, ": plain array has shape ", shape_text(a.shape), ", expected [N,4] = (t, x, y, p)");
      const bool seconds = a.descr[1] == 'f';
      for (int64_t i = 0; i < n; ++i)
        push_checked(seconds ? static_cast<int64_t>(std::llround(a.get_double(4 * i) * 1e6)) : a.get_int(4 * i),
                     a.get_double(4 * i + 1), a.get_double(4 * i + 2), polarity(a.get_int(4 * i + 3), path, i), i);
    }
  }

 private:
  static std::string field_list(const NpyArray& a) {
    std::string s;
    for (const auto& f : a.fields) s += (s.empty() ? "" : ", ") + f.name;
    return s;
  }
  static std::string shape_text(const std::vector<int64_t>& s) {
    std::string r = "[";
    for (size_t i = 0; i < s.size(); ++i) r += (i ? "," : "") + std::to_string(s[i]);
    return r + "]";
  }
  // Little-endian integer fields (our writer's layout and most others): column loops instead of a
  // per-element type dispatch, ~20x faster. Returns false for other types (the general path).
  template <class T>
  static bool column(const NpyArray& a, int64_t n, const NpyField* f, T* out, int64_t lo, int64_t hi) {
    bool ok = true;
    const auto load = [&](auto tag) {
      using S = decltype(tag);
      const uint8_t* src = a.data.data() + f->offset;
      for (int64_t i = 0; i < n; ++i) {
        S v;
        std::memcpy(&v, src + static_cast<size_t>(i) * a.item_size, sizeof(S));
        if constexpr (std::is_signed_v<S>) ok &= (static_cast<int64_t>(v) >= lo) & (static_cast<int64_t>(v) <= hi);
        else ok &= static_cast<uint64_t>(v) <= static_cast<uint64_t>(hi);
        out[i] = static_cast<T>(v);
      }
    };
    const std::string& ty = f->type;
    if (ty == "<i8") load(int64_t{});
    else if (ty == "<u8") load(uint64_t{});
    else if (ty == "<i4") load(int32_t{});
    else if (ty == "<u4") load(uint32_t{});
    else if (ty == "<i2") load(int16_t{});
    else if (ty == "<u2") load(uint16_t{});
    else if (ty == "|i1") load(int8_t{});
    else load(uint8_t{});  // "|u1", "|b1"
    return ok;
  }
  // Little-endian integer fields (our writer's layout and most others) go column by column into
  // the stream's own arrays, range-checked on the way. Returns false for other types or any bad
  // value: the general per-element path then runs (and names the bad event).
  bool integer_columns(const NpyArray& a, int64_t n, const NpyField* ft, const NpyField* fx, const NpyField* fy,
                       const NpyField* fp) {
    static const std::set<std::string> kInts = {"<i8", "<u8", "<i4", "<u4", "<i2", "<u2", "|i1", "|u1", "|b1"};
    for (const NpyField* f : {ft, fx, fy, fp})
      if (!kInts.count(f->type)) return false;
    const size_t m = static_cast<size_t>(n);
    ev_.t.resize(m);
    ev_.x.resize(m);
    ev_.y.resize(m);
    ev_.p.resize(m);
    bool ok = column(a, n, ft, ev_.t.data(), INT64_MIN, INT64_MAX);
    ok &= column(a, n, fx, ev_.x.data(), 0, 65535);
    ok &= column(a, n, fy, ev_.y.data(), 0, 65535);
    ok &= column(a, n, fp, ev_.p.data(), -1, 1);
    int8_t* P = ev_.p.data();
    const int64_t* T = ev_.t.data();
    for (size_t k = 0; k < m; ++k) {
      ok &= k == 0 || T[k] >= T[k - 1];
      P[k] = P[k] == 1 ? 1 : -1;
    }
    if (!ok) ev_ = EventStream();
    return ok;
  }
  void push_checked(int64_t t, double x, double y, int8_t p, int64_t i) {
    if (!(x >= 0 && x <= 65535 && y >= 0 && y <= 65535) || x != std::floor(x) || y != std::floor(y))
      fail("events", info_.path, ": event ", i, " has coordinates (", x, ", ", y, "), expected integer pixels");
    if (!ev_.empty() && t < ev_.t.back())
      fail("events", info_.path, ": time goes backwards at event ", i, ": ", t, " us after ", ev_.t.back(), " us");
    ev_.push(static_cast<uint16_t>(x), static_cast<uint16_t>(y), t, p);
  }
};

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

// .npz: a zip of .npy members, stored or deflated. Either one events array (structured or
// [N,4], as for .npy) or separate t, x, y, p members (np.savez(f, t=..., x=..., y=..., p=...)).
class NpzReader : public MemoryReader {
 public:
  explicit NpzReader(const std::string& path) {
    info_.path = path;
    info_.format = "npz";
    auto members = read_zip(path, "npz");
    auto arr = [&](const std::string& k) { return npy_parse(members[k].data(), members[k].size(), path + ":" + k); };
    if (members.count("t.npy") && members.count("x.npy") && members.count("y.npy") && members.count("p.npy")) {
      const NpyArray t = arr("t.npy"), x = arr("x.npy"), y = arr("y.npy"), p = arr("p.npy");
      const int64_t n = t.count();
      if (x.count() != n || y.count() != n || p.count() != n)
        fail("npz", path, ": members t, x, y, p have ", n, ", ", x.count(), ", ", y.count(), ", ", p.count(), " entries");
      const bool seconds = t.descr[1] == 'f';
      for (int64_t i = 0; i < n; ++i) {
        const int64_t tt = seconds ? static_cast<int64_t>(std::llround(t.get_double(i) * 1e6)) : t.get_int(i);
        const int64_t xx = x.get_int(i), yy = y.get_int(i);
        if (xx < 0 || yy < 0 || xx > 65535 || yy > 65535) fail("npz", path, ": event ", i, " at (", xx, ", ", yy, ")");
        if (!ev_.empty() && tt < ev_.t.back()) fail("npz", path, ": time goes backwards at event ", i);
        ev_.push(static_cast<uint16_t>(xx), static_cast<uint16_t>(yy), tt, polarity(p.get_int(i), path, i));
      }
      return;
    }
    for (auto& [name, bytes] : members) {
      if (name.size() < 4 || name.compare(name.size() - 4, 4, ".npy") != 0) continue;
      NpyReader r(path + ":" + name, npy_parse(bytes.data(), bytes.size(), path + ":" + name));
      while (r.read(ev_, 1 << 22)) {
      }
      return;
    }
    fail("npz", path, ": no .npy member with events (expected one events array or t, x, y, p members)");
  }
};

bool ends_with(const std::string& s, const std::string& e) {
  return s.size() >= e.size() && std::equal(e.rbegin(), e.rend(), s.rbegin(),
                                            [](char a, char b) { return std::tolower(a) == std::tolower(b); });
}

}  // namespace

std::unique_ptr<EventReader> open_event_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) fail("events", path, ": cannot open");
  char head[16] = {0};
  f.read(head, sizeof(head));
  if (std::memcmp(head, "\x93NUMPY", 6) == 0) return std::make_unique<NpyReader>(path);
  if (std::memcmp(head, "#!AER-DAT4", 10) == 0) return open_aedat4(path);
  if (std::memcmp(head, "#!AER-DAT2", 10) == 0) return std::make_unique<Aedat2Reader>(path);
  if (std::memcmp(head, "#!AER-DAT", 9) == 0)
    fail("events", path, ": unsupported AEDAT version '", std::string(head, 12), "' (2.0 and 4.0 are supported)");
  if (std::memcmp(head, "\x89HDF", 4) == 0) return open_hdf5_events(path);
  if (std::memcmp(head, "PK\x03\x04", 4) == 0 || ends_with(path, ".npz")) return std::make_unique<NpzReader>(path);
  if (ends_with(path, ".dat")) return std::make_unique<DatReader>(path);
  if (ends_with(path, ".raw")) {
    EventFileInfo probe;
    f.clear();
    f.seekg(0);
    read_percent_header(f, path, probe);
    auto it = probe.header.find("evt");
    const std::string v = it == probe.header.end() ? "" : it->second;
    if (v == "2.0") return std::make_unique<Evt2Reader>(path);
    if (v == "3.0") return std::make_unique<Evt3Reader>(path);
    auto fmt = probe.header.find("format");
    if (fmt != probe.header.end() && fmt->second.rfind("EVT3", 0) == 0) return std::make_unique<Evt3Reader>(path);
    if (fmt != probe.header.end() && fmt->second.rfind("EVT2", 0) == 0) return std::make_unique<Evt2Reader>(path);
    fail("events", path, ": RAW header names no supported encoding ('% evt 2.0' / '% evt 3.0'), got '", v, "'");
  }
  if (ends_with(path, ".txt")) return std::make_unique<TextReader>(path);
  fail("events", path, ": unknown event file format (expected .raw EVT2/EVT3, .dat, .npy, .txt or HDF5 .h5/.hdf5)");
}

EventStream read_event_file(const std::string& path, int64_t t0, int64_t t1, EventFileInfo* info, DecodeStats* stats) {
  auto r = open_event_file(path);
  EventStream all;
  if (r->info().format.find("-h5") != std::string::npos && (t0 != INT64_MIN || t1 != INT64_MAX)) {
    all = read_hdf5_window(path, t0, t1);  // seeks with ms_to_idx instead of decoding from the start
  } else if (t0 == INT64_MIN && t1 == INT64_MAX) {
    // Whole file: decode straight into the result; reserve ~ one event per 3 bytes (EVT2: 4-byte words).
    std::error_code ec;
    const auto bytes = std::filesystem::file_size(path, ec);
    const std::string& fmt = r->info().format;
    if (!ec && (fmt == "evt2" || fmt == "evt3" || fmt == "dat")) all.reserve(static_cast<size_t>(bytes / 3));
    while (r->read(all, size_t{1} << 40)) {  // one call: in-memory formats hand their arrays over
    }
  } else {
    if (t0 != INT64_MIN) r->seek(t0);  // RAW: skip to near t0 instead of decoding from the start
    EventStream chunk;
    // Chunks grow from 4 Ki to 1 Mi events: a short window stops decoding soon after t1.
    for (size_t want = 1 << 12;; want = std::min<size_t>(want * 2, 1 << 20)) {
      chunk.x.clear();
      chunk.y.clear();
      chunk.t.clear();
      chunk.p.clear();
      const bool more = r->read(chunk, want);
      const size_t a = chunk.lower_index(t0), b = t1 == INT64_MAX ? chunk.size() : chunk.lower_index(t1);
      if (a < b) all.append(chunk.slice_index(a, b));
      if (!more || (!chunk.empty() && chunk.t.back() >= t1)) break;
    }
  }
  EventFileInfo inf = r->info();
  if (!inf.width) {
    int mx = 0, my = 0;
    for (size_t i = 0; i < all.size(); ++i) {
      mx = std::max<int>(mx, all.x[i]);
      my = std::max<int>(my, all.y[i]);
    }
    if (!all.empty()) {
      inf.width = mx + 1;
      inf.height = my + 1;
      inf.geometry_source = "data";
    }
  }
  all.width = inf.width;
  all.height = inf.height;
  if (info) *info = inf;
  if (stats) *stats = r->stats();
  return all;
}

void write_npy_events(const std::string& path, const EventStream& ev) {
  ev.check(path);
  NpyArray a;
  a.shape = {static_cast<int64_t>(ev.size())};
  a.fields = {{"t", "<i8", 0, 8}, {"x", "<u2", 8, 2}, {"y", "<u2", 10, 2}, {"p", "|i1", 12, 1}};
  a.item_size = 13;
  a.data.resize(ev.size() * 13);
  for (size_t i = 0; i < ev.size(); ++i) {
    uint8_t* d = a.data.data() + 13 * i;
    std::memcpy(d, &ev.t[i], 8);
    std::memcpy(d + 8, &ev.x[i], 2);
    std::memcpy(d + 10, &ev.y[i], 2);
    std::memcpy(d + 12, &ev.p[i], 1);
  }
  npy_save(path, a);
}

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
