// AEDAT 4.0 (iniVation DV): "#!AER-DAT4.0\r\n", i32 header size, a FlatBuffer IOHeader
// {compression: i32 (0 none, 1/2 LZ4, 3/4 ZSTD), dataTablePosition: i64, infoNode: string (XML)},
// then packets {i32 stream id, i32 size, payload}; each payload (compressed as the header says) is
// a size-prefixed FlatBuffer; "EVTS" packets hold EventPacket{elements: [Event]}, Event = 16-byte
// struct {i64 t (us, absolute), i16 x, i16 y, u8 polarity, 3 pad}. The FlatBuffers are read by
// hand with every offset bounds-checked.
#include "events/formats.h"

#include <lz4frame.h>
#include <zstd.h>

#include <cstring>
#include <fstream>
#include <vector>

#include "core/error.h"
#include "events/reader.h"

namespace evn::events {
namespace {

// Bounds-checked little-endian FlatBuffer access over one buffer.
struct Fb {
  const uint8_t* d;
  size_t n;
  const std::string& src;
  const char* what;
  template <class T>
  T get(size_t off) const {
    if (off > n || n - off < sizeof(T)) fail("aedat4", src, ": ", what, " offset ", off, " outside its ", n, " bytes");
    T v;
    std::memcpy(&v, d + off, sizeof(T));
    return v;
  }
  // Position of field `i` in the table at `table`, or 0 when absent.
  size_t field(size_t table, int i) const {
    const int32_t so = get<int32_t>(table);
    const int64_t vt = static_cast<int64_t>(table) - so;
    if (vt < 0 || static_cast<size_t>(vt) >= n) fail("aedat4", src, ": ", what, " vtable offset out of range");
    const uint16_t vsize = get<uint16_t>(static_cast<size_t>(vt));
    if (4 + 2 * static_cast<size_t>(i) + 2 > vsize) return 0;
    const uint16_t fo = get<uint16_t>(static_cast<size_t>(vt) + 4 + 2 * static_cast<size_t>(i));
    return fo ? table + fo : 0;
  }
  size_t deref(size_t pos) const { return pos + get<uint32_t>(pos); }  // uoffset
};

std::string xml_attr_after(const std::string& xml, size_t from, const std::string& key) {
  const std::string k = "key=\"" + key + "\"";
  const size_t a = xml.find(k, from);
  if (a == std::string::npos) return "";
  const size_t b = xml.find('>', a), e = xml.find('<', b);
  return b == std::string::npos || e == std::string::npos ? "" : xml.substr(b + 1, e - b - 1);
}

class Aedat4Reader : public EventReader {
 public:
  explicit Aedat4Reader(const std::string& path) : f_(path, std::ios::binary) {
    info_.path = path;
    info_.format = "aedat4";
    if (!f_) fail("aedat4", path, ": cannot open");
    char magic[14];
    f_.read(magic, 14);
    if (f_.gcount() != 14 || std::memcmp(magic, "#!AER-DAT4.0\r\n", 14) != 0)
      fail("aedat4", path, ": bad magic, expected '#!AER-DAT4.0'");
    int32_t hs = 0;
    f_.read(reinterpret_cast<char*>(&hs), 4);
    if (!f_ || hs <= 8 || hs > (16 << 20)) fail("aedat4", path, ": header size ", hs, " at offset 14 is invalid");
    std::vector<uint8_t> h(static_cast<size_t>(hs));
    f_.read(reinterpret_cast<char*>(h.data()), hs);
    if (f_.gcount() != hs) fail("aedat4", path, ": truncated header (", f_.gcount(), " of ", hs, " bytes)");
    Fb fb{h.data(), h.size(), path, "IOHeader"};
    const size_t table = fb.deref(0);
    const size_t fc = fb.field(table, 0), fd = fb.field(table, 1), fi = fb.field(table, 2);
    compression_ = fc ? fb.get<int32_t>(fc) : 0;
    data_table_ = fd ? fb.get<int64_t>(fd) : -1;
    if (compression_ < 0 || compression_ > 4) fail("aedat4", path, ": unknown compression ", compression_, " in the header");
    info_.header["compression"] = std::to_string(compression_);
    if (fi) {
      const size_t s = fb.deref(fi);
      const uint32_t len = fb.get<uint32_t>(s);
      if (s + 4 + len > h.size()) fail("aedat4", path, ": infoNode string outside the header");
      xml_.assign(reinterpret_cast<const char*>(h.data() + s + 4), len);
    }
    // The events stream: the node whose typeIdentifier is EVTS; its name is the stream id.
    const size_t ev = xml_.find(">EVTS<");
    if (ev == std::string::npos) fail("aedat4", path, ": no events stream (typeIdentifier EVTS) in the header");
    const size_t node = xml_.rfind("<node name=\"", ev);
    if (node == std::string::npos) fail("aedat4", path, ": malformed infoNode XML");
    stream_id_ = std::atoi(xml_.c_str() + node + 12);
    const std::string sx = xml_attr_after(xml_, ev, "sizeX"), sy = xml_attr_after(xml_, ev, "sizeY");
    if (!sx.empty() && !sy.empty()) {
      info_.width = std::atoi(sx.c_str());
      info_.height = std::atoi(sy.c_str());
      info_.geometry_source = "header";
    }
    info_.header["tsOffset"] = xml_attr_after(xml_, ev, "tsOffset");
    info_.header["events_stream"] = std::to_string(stream_id_);
    pos_ = 18 + static_cast<uint64_t>(hs);
    f_.seekg(0, std::ios::end);
    file_size_ = static_cast<uint64_t>(f_.tellg());
  }

  bool read(EventStream& out, size_t max_events) override {
    const size_t start = out.size();
    while (out.size() - start < max_events) {
      if (pending_next_ < pending_.size()) {  // events left from the last packet
        const size_t take = std::min(pending_.size() - pending_next_, max_events - (out.size() - start));
        out.append(pending_.slice_index(pending_next_, pending_next_ + take));
        pending_next_ += take;
        continue;
      }
      if (data_table_ > 0 && static_cast<int64_t>(pos_) >= data_table_) return false;
      int32_t head[2];
      f_.seekg(static_cast<std::streamoff>(pos_));
      f_.read(reinterpret_cast<char*>(head), 8);
      if (f_.gcount() == 0) return false;
      if (f_.gcount() != 8) fail("aedat4", info_.path, ": truncated packet header at offset ", pos_);
      const int32_t sid = head[0], size = head[1];
      if (size < 0 || static_cast<uint64_t>(size) > file_size_ - std::min(file_size_, pos_ + 8))
        fail("aedat4", info_.path, ": truncated packet at offset ", pos_, ": size ", size, " exceeds the ",
             file_size_ - std::min(file_size_, pos_ + 8), " bytes left");
      std::vector<uint8_t> payload(static_cast<size_t>(size));
      f_.read(reinterpret_cast<char*>(payload.data()), size);
      if (f_.gcount() != size)
        fail("aedat4", info_.path, ": truncated packet at offset ", pos_, " (", f_.gcount(), " of ", size, " bytes)");
      const uint64_t at = pos_;
      pos_ += 8 + static_cast<uint64_t>(size);
      ++stats_.words;
      if (sid != stream_id_) {
        ++stats_.skipped_other;  // IMU, triggers, frames
        continue;
      }
      // A packet whose payload fails to decompress or parse loses only its own events: the
      // framing (stream id, size) still locates the next one. Structural damage (the header, a
      // truncated file) still throws.
      try {
        decode(decompress(payload, at), at);
      } catch (const Error& e) {
        pending_ = EventStream();
        pending_next_ = 0;
        ++stats_.bad_packets;
        if (stats_.bad_packet_offsets.size() < DecodeStats::kMaxBadOffsets) stats_.bad_packet_offsets.push_back({at, e.what()});
      }
    }
    return true;
  }

 private:
  std::vector<uint8_t> decompress(const std::vector<uint8_t>& in, uint64_t at) {
    if (compression_ == 0) return in;
    std::vector<uint8_t> out;
    if (compression_ <= 2) {
      LZ4F_dctx* c = nullptr;
      LZ4F_createDecompressionContext(&c, LZ4F_VERSION);
      size_t ip = 0;
      out.resize(std::max<size_t>(in.size() * 4, 1 << 16));
      size_t op = 0;
      for (;;) {
        size_t isz = in.size() - ip, osz = out.size() - op;
        const size_t r = LZ4F_decompress(c, out.data() + op, &osz, in.data() + ip, &isz, nullptr);
        if (LZ4F_isError(r)) {
          LZ4F_freeDecompressionContext(c);
          fail("aedat4", info_.path, ": LZ4 error in packet at offset ", at, ": ", LZ4F_getErrorName(r));
        }
        ip += isz;
        op += osz;
        if (r == 0) break;
        if (ip >= in.size() && osz == 0) {
          LZ4F_freeDecompressionContext(c);
          fail("aedat4", info_.path, ": truncated LZ4 frame in packet at offset ", at);
        }
        if (op == out.size()) {
          if (out.size() > std::min<size_t>(size_t{1} << 30, in.size() * 256 + (1 << 16))) {
            LZ4F_freeDecompressionContext(c);
            fail("aedat4", info_.path, ": packet at offset ", at, " decompresses beyond 1 GiB");
          }
          out.resize(out.size() * 2);
        }
      }
      LZ4F_freeDecompressionContext(c);
      out.resize(op);
    } else {
      ZSTD_DStream* z = ZSTD_createDStream();
      ZSTD_inBuffer ib{in.data(), in.size(), 0};
      std::vector<uint8_t> chunk(1 << 16);
      for (;;) {
        ZSTD_outBuffer ob{chunk.data(), chunk.size(), 0};
        const size_t r = ZSTD_decompressStream(z, &ob, &ib);
        if (ZSTD_isError(r)) {
          ZSTD_freeDStream(z);
          fail("aedat4", info_.path, ": ZSTD error in packet at offset ", at, ": ", ZSTD_getErrorName(r));
        }
        out.insert(out.end(), chunk.data(), chunk.data() + ob.pos);
        if (out.size() > std::min<size_t>(size_t{1} << 30, in.size() * 1024 + (1 << 16))) {
          ZSTD_freeDStream(z);
          fail("aedat4", info_.path, ": packet at offset ", at, " decompresses beyond 1 GiB");
        }
        if (r == 0) break;
        if (ib.pos == ib.size && ob.pos == 0) {
          ZSTD_freeDStream(z);
          fail("aedat4", info_.path, ": truncated ZSTD frame in packet at offset ", at);
        }
      }
      ZSTD_freeDStream(z);
    }
    return out;
  }

  void decode(const std::vector<uint8_t>& b, uint64_t at) {
    pending_ = EventStream();
    pending_next_ = 0;
    Fb fb{b.data(), b.size(), info_.path, "EventPacket"};
    // Size-prefixed buffer: u32 size, then the root uoffset (relative to byte 4), then "EVTS".
    const uint32_t sz = fb.get<uint32_t>(0);
    if (static_cast<size_t>(sz) + 4 > b.size()) fail("aedat4", info_.path, ": packet at offset ", at, " has a bad size prefix");
    Fb body{b.data() + 4, sz, info_.path, "EventPacket"};
    if (sz >= 8 && std::memcmp(b.data() + 8, "EVTS", 4) != 0)
      fail("aedat4", info_.path, ": packet at offset ", at, " is not an EventPacket (identifier ",
           std::string(reinterpret_cast<const char*>(b.data() + 8), 4), ")");
    const size_t table = body.deref(0);
    const size_t fe = body.field(table, 0);
    if (!fe) return;
    const size_t vec = body.deref(fe);
    const uint32_t count = body.get<uint32_t>(vec);
    if (static_cast<uint64_t>(count) * 16 > sz - std::min<size_t>(sz, vec + 4))
      fail("aedat4", info_.path, ": packet at offset ", at, " claims ", count, " events beyond its ", sz, " bytes");
    const uint8_t* e = b.data() + 4 + vec + 4;
    pending_.reserve(count);
    for (uint32_t i = 0; i < count; ++i, e += 16) {
      int64_t t;
      int16_t x, y;
      std::memcpy(&t, e, 8);
      std::memcpy(&x, e + 8, 2);
      std::memcpy(&y, e + 10, 2);
      const bool p = e[12] != 0;
      if (x < 0 || y < 0 || (info_.width && (x >= info_.width || y >= info_.height))) {
        ++stats_.out_of_bounds;
        continue;
      }
      if (t < last_t_) {
        ++stats_.time_clamped;
        t = last_t_;
      }
      last_t_ = t;
      pending_.push(static_cast<uint16_t>(x), static_cast<uint16_t>(y), t, p ? 1 : -1);
    }
  }

  std::ifstream f_;
  std::string xml_;
  int32_t compression_ = 0, stream_id_ = 0;
  int64_t data_table_ = -1;
  uint64_t pos_ = 0, file_size_ = 0;
  int64_t last_t_ = INT64_MIN;
  EventStream pending_;
  size_t pending_next_ = 0;
};

}  // namespace

std::unique_ptr<EventReader> open_aedat4(const std::string& path) { return std::make_unique<Aedat4Reader>(path); }

}  // namespace evn::events
