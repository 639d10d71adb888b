// AEDAT 4.0 (iniVation DV): "#!AER-DAT4.0\r\n", i32 header size, a FlatBuffer IOHeader
// {compression: i32 (0 none, 1/2 LZ4, 3/4 ZSTD), dataTablePosition: i64, infoNode: string (XML)},
// then packets {i32 stream id, i32 size, payload}; each payload (compressed as the header says) is
// a size-prefixed FlatBuffer; "EVTS" packets hold EventPacket{elements: [Event]}, Event = 16-byte
// struct {i64 t (us, absolute), i16 x, i16 y, u8 polarity, 3 pad}. The FlatBuffers are read by
// hand with every offset bounds-checked.
#include "events/formats.h"
#include "events/aedat4_frames.h"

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

// The file header: magic, size, the IOHeader FlatBuffer.
struct Aedat4Header {
  int32_t compression = 0;
  int64_t data_table = -1;
  std::string xml;
  uint64_t first_packet = 0;
};
Aedat4Header read_aedat4_header(std::ifstream& f, const std::string& path) {
  Aedat4Header r;
  char magic[14];
  f.read(magic, 14);
  if (f.gcount() != 14 || std::memcmp(magic, "#!AER-DAT4.0\r\n", 14) != 0)
    fail("aedat4", path, ": bad magic, expected '#!AER-DAT4.0'");
  int32_t hs = 0;
  f.read(reinterpret_cast<char*>(&hs), 4);
  if (!f || hs <= 8 || hs > (16 << 20)) fail("aedat4", path, ": header size ", hs, " at offset 14 is invalid");
  std::vector<uint8_t> h(static_cast<size_t>(hs));
  f.read(reinterpret_cast<char*>(h.data()), hs);
  if (f.gcount() != hs) fail("aedat4", path, ": truncated header (", f.gcount(), " of ", hs, " bytes)");
  Fb fb{h.data(), h.size(), path, "IOHeader"};
  const size_t table = fb.deref(0);
  const size_t fc = fb.field(table, 0), fd = fb.field(table, 1), fi = fb.field(table, 2);
  r.compression = fc ? fb.get<int32_t>(fc) : 0;
  r.data_table = fd ? fb.get<int64_t>(fd) : -1;
  if (r.compression < 0 || r.compression > 4) fail("aedat4", path, ": unknown compression ", r.compression, " in the header");
  if (fi) {
    const size_t s = fb.deref(fi);
    const uint32_t len = fb.get<uint32_t>(s);
    if (s + 4 + len > h.size()) fail("aedat4", path, ": infoNode string outside the header");
    r.xml.assign(reinterpret_cast<const char*>(h.data() + s + 4), len);
  }
  r.first_packet = 18 + static_cast<uint64_t>(hs);
  return r;
}

std::vector<uint8_t> aedat4_decompress(const std::vector<uint8_t>& in, int32_t compression, const std::string& path,
                                      uint64_t at) {
  if (compression == 0) return in;
  std::vector<uint8_t> out;
  if (compression <= 2) {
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
        fail("aedat4", path, ": LZ4 error in packet at offset ", at, ": ", LZ4F_getErrorName(r));
      }
      ip += isz;
      op += osz;
      if (r == 0) break;
      if (ip >= in.size() && osz == 0) {
        LZ4F_freeDecompressionContext(c);
        fail("aedat4", path, ": truncated LZ4 frame in packet at offset ", at);
      }
      if (op == out.size()) {
        if (out.size() > std::min<size_t>(size_t{1} << 30, in.size() * 256 + (1 << 16))) {
          LZ4F_freeDecompressionContext(c);
          fail("aedat4", path, ": packet at offset ", at, " decompresses beyond 1 GiB");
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
        fail("aedat4", path, ": ZSTD error in packet at offset ", at, ": ", ZSTD_getErrorName(r));
      }
      out.insert(out.end(), chunk.data(), chunk.data() + ob.pos);
      if (out.size() > std::min<size_t>(size_t{1} << 30, in.size() * 1024 + (1 << 16))) {
        ZSTD_freeDStream(z);
        fail("aedat4", path, ": packet at offset ", at, " decompresses beyond 1 GiB");
      }
      if (r == 0) break;
      if (ib.pos == ib.size && ob.pos == 0) {
        ZSTD_freeDStream(z);
        fail("aedat4", path, ": truncated ZSTD frame in packet at offset ", at);
      }
    }
    ZSTD_freeDStream(z);
  }
  return out;
}

class Aedat4Reader : public EventReader {
 public:
  explicit Aedat4Reader(const std::string& path) : f_(path, std::ios::binary) {
    info_.path = path;
    info_.format = "aedat4";
    if (!f_) fail("aedat4", path, ": cannot open");
    const Aedat4Header h = read_aedat4_header(f_, path);
    compression_ = h.compression;
    data_table_ = h.data_table;
    xml_ = h.xml;
    info_.header["compression"] = std::to_string(compression_);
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
    pos_ = h.first_packet;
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
    return aedat4_decompress(in, compression_, info_.path, at);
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

namespace {

// The stream id of the stream whose typeIdentifier is `type`, or -1.
int stream_id_of(const std::string& xml, const char* type) {
  const size_t at = xml.find(std::string(">") + type + "<");
  if (at == std::string::npos) return -1;
  const size_t node = xml.rfind("<node name=\"", at);
  return node == std::string::npos ? -1 : std::atoi(xml.c_str() + node + 12);
}

struct FramePacket {
  Aedat4FrameInfo info;
  std::vector<uint8_t> buffer;  // the decompressed FlatBuffer
  size_t pixels = 0;            // offset of the pixel bytes in buffer
};

// Reads and parses the Frame packet at `at` (its payload of `size` bytes follows the 8-byte head).
FramePacket read_frame_packet(std::ifstream& f, const std::string& path, int32_t compression, uint64_t at,
                              int32_t size) {
  std::vector<uint8_t> payload(static_cast<size_t>(size));
  f.seekg(static_cast<std::streamoff>(at + 8));
  f.read(reinterpret_cast<char*>(payload.data()), size);
  if (f.gcount() != size) fail("aedat4", path, ": truncated frame packet at offset ", at);
  FramePacket p;
  p.buffer = aedat4_decompress(payload, compression, path, at);
  const std::vector<uint8_t>& b = p.buffer;
  Fb fb{b.data(), b.size(), path, "Frame"};
  const uint32_t sz = fb.get<uint32_t>(0);
  if (static_cast<size_t>(sz) + 4 > b.size()) fail("aedat4", path, ": frame packet at offset ", at, " has a bad size prefix");
  if (sz < 8 || std::memcmp(b.data() + 8, "FRME", 4) != 0)
    fail("aedat4", path, ": packet at offset ", at, " of the frames stream is not a Frame (identifier ",
         sz >= 8 ? std::string(reinterpret_cast<const char*>(b.data() + 8), 4) : std::string("none"), ")");
  Fb body{b.data() + 4, sz, path, "Frame"};
  const size_t table = body.deref(0);
  auto i64 = [&](int k) { const size_t o = body.field(table, k); return o ? body.get<int64_t>(o) : int64_t{0}; };
  auto i16 = [&](int k) { const size_t o = body.field(table, k); return o ? body.get<int16_t>(o) : int16_t{0}; };
  Aedat4FrameInfo& fi = p.info;
  fi.packet_offset = at;
  fi.t_us = i64(0);
  fi.exposure_start_us = i64(3);
  fi.exposure_end_us = i64(4);
  {
    const size_t o = body.field(table, 5);
    fi.format = o ? body.get<int8_t>(o) : 0;
  }
  fi.width = i16(6);
  fi.height = i16(7);
  const int ch = fi.format == 0 ? 1 : fi.format == 16 ? 3 : fi.format == 24 ? 4 : 0;
  if (ch == 0) fail("aedat4", path, ": frame at offset ", at, " has format ", fi.format, ", expected 0 (grey), 16 (BGR) or 24 (BGRA)");
  if (fi.width <= 0 || fi.height <= 0)
    fail("aedat4", path, ": frame at offset ", at, " is ", fi.width, "x", fi.height);
  const size_t fp = body.field(table, 10);
  if (!fp) fail("aedat4", path, ": frame at offset ", at, " has no pixels");
  const size_t vec = body.deref(fp);
  const uint32_t n = body.get<uint32_t>(vec);
  const uint64_t want = static_cast<uint64_t>(fi.width) * fi.height * ch;
  if (n != want || vec + 4 + static_cast<uint64_t>(n) > sz)
    fail("aedat4", path, ": frame at offset ", at, " holds ", n, " pixel bytes, expected ", fi.width, "x", fi.height, "x", ch,
         " = ", want);
  p.pixels = 4 + vec + 4;
  return p;
}

// Calls fn(offset, size) for every packet of stream `sid`.
template <class Fn>
void for_each_packet(std::ifstream& f, const std::string& path, const Aedat4Header& h, int sid, Fn fn) {
  f.seekg(0, std::ios::end);
  const uint64_t file_size = static_cast<uint64_t>(f.tellg());
  uint64_t pos = h.first_packet;
  while (pos + 8 <= file_size && !(h.data_table > 0 && static_cast<int64_t>(pos) >= h.data_table)) {
    int32_t head[2];
    f.seekg(static_cast<std::streamoff>(pos));
    f.read(reinterpret_cast<char*>(head), 8);
    if (f.gcount() != 8) fail("aedat4", path, ": truncated packet header at offset ", pos);
    if (head[1] < 0 || static_cast<uint64_t>(head[1]) > file_size - pos - 8)
      fail("aedat4", path, ": truncated packet at offset ", pos, ": size ", head[1], " exceeds the ", file_size - pos - 8,
           " bytes left");
    if (head[0] == sid) fn(pos, head[1]);
    pos += 8 + static_cast<uint64_t>(head[1]);
  }
}

}  // namespace

bool aedat4_has_frames(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) fail("aedat4", path, ": cannot open");
  return stream_id_of(read_aedat4_header(f, path).xml, "FRME") >= 0;
}

std::vector<Aedat4FrameInfo> aedat4_frames(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) fail("aedat4", path, ": cannot open");
  const Aedat4Header h = read_aedat4_header(f, path);
  const int sid = stream_id_of(h.xml, "FRME");
  if (sid < 0) fail("aedat4", path, ": no frames stream (typeIdentifier FRME) in the header");
  std::vector<Aedat4FrameInfo> out;
  for_each_packet(f, path, h, sid, [&](uint64_t at, int32_t size) {
    out.push_back(read_frame_packet(f, path, h.compression, at, size).info);
  });
  return out;
}

std::vector<uint8_t> aedat4_frame_gray(const std::string& path, const Aedat4FrameInfo& frame) {
  std::ifstream f(path, std::ios::binary);
  if (!f) fail("aedat4", path, ": cannot open");
  const Aedat4Header h = read_aedat4_header(f, path);
  int32_t head[2] = {0, 0};
  f.seekg(static_cast<std::streamoff>(frame.packet_offset));
  f.read(reinterpret_cast<char*>(head), 8);
  if (f.gcount() != 8 || head[0] != stream_id_of(h.xml, "FRME") || head[1] < 0)
    fail("aedat4", path, ": no frame packet at offset ", frame.packet_offset);
  const FramePacket p = read_frame_packet(f, path, h.compression, frame.packet_offset, head[1]);
  const size_t n = static_cast<size_t>(p.info.width) * p.info.height;
  const int ch = p.info.format == 0 ? 1 : p.info.format == 16 ? 3 : 4;
  const uint8_t* px = p.buffer.data() + p.pixels;
  std::vector<uint8_t> g(n);
  for (size_t i = 0; i < n; ++i)
    g[i] = ch == 1 ? px[i]
                   : static_cast<uint8_t>((114 * px[ch * i] + 587 * px[ch * i + 1] + 299 * px[ch * i + 2] + 500) / 1000);
  return g;
}

std::unique_ptr<EventReader> open_aedat4(const std::string& path) { return std::make_unique<Aedat4Reader>(path); }

}  // namespace evn::events
