#include "core/zip.h"

#include <zlib.h>

#include "core/error.h"
#include "core/file_io.h"

namespace evn {

std::map<std::string, std::vector<uint8_t>> parse_zip(const uint8_t* d, size_t n, const std::string& path,
                                                      const std::string& what) {
  auto u16 = [&](size_t o) -> uint32_t {
    if (o + 2 > n) fail(what.c_str(), path, ": truncated zip at offset ", o);
    return d[o] | (d[o + 1] << 8);
  };
  auto u32 = [&](size_t o) -> uint32_t {
    if (o + 4 > n) fail(what.c_str(), path, ": truncated zip at offset ", o);
    return d[o] | (d[o + 1] << 8) | (d[o + 2] << 16) | (uint32_t(d[o + 3]) << 24);
  };
  // End of central directory (scan back over a comment of up to 64 KiB).
  size_t eocd = std::string::npos;
  for (size_t o = n >= 22 ? n - 22 : 0; o + 22 <= n && o + 65557 >= n; --o) {
    if (u32(o) == 0x06054b50) { eocd = o; break; }
    if (o == 0) break;
  }
  if (eocd == std::string::npos) fail(what.c_str(), path, ": not a zip file (no end of central directory)");
  const uint32_t entries = u16(eocd + 10), cd = u32(eocd + 16);
  std::map<std::string, std::vector<uint8_t>> out;
  size_t o = cd;
  for (uint32_t e = 0; e < entries; ++e) {
    if (u32(o) != 0x02014b50) fail(what.c_str(), path, ": bad central directory entry at offset ", o);
    const uint32_t method = u16(o + 10), csize = u32(o + 20), usize = u32(o + 24);
    const uint32_t nlen = u16(o + 28), xlen = u16(o + 30), clen = u16(o + 32), local = u32(o + 42);
    if (o + 46 + nlen > n) fail(what.c_str(), path, ": truncated name at offset ", o);
    const std::string name(reinterpret_cast<const char*>(d + o + 46), nlen);
    if (csize == 0xFFFFFFFFu || usize == 0xFFFFFFFFu) fail(what.c_str(), path, ": member '", name, "' uses ZIP64 (not supported)");
    if (u32(local) != 0x04034b50) fail(what.c_str(), path, ": bad local header for '", name, "' at offset ", local);
    const size_t data = local + 30 + u16(local + 26) + u16(local + 28);
    if (data + csize > n) fail(what.c_str(), path, ": member '", name, "' extends past the end of the file");
    std::vector<uint8_t> bytes;
    if (method == 0) {
      bytes.assign(d + data, d + data + csize);
    } else if (method == 8) {
      bytes.resize(usize);
      z_stream z{};
      inflateInit2(&z, -MAX_WBITS);  // raw deflate
      z.next_in = const_cast<Bytef*>(d + data);
      z.avail_in = csize;
      z.next_out = bytes.data();
      z.avail_out = usize;
      const int r = inflate(&z, Z_FINISH);
      inflateEnd(&z);
      if (r != Z_STREAM_END || z.total_out != usize)
        fail(what.c_str(), path, ": member '", name, "' failed to inflate (zlib ", r, ")");
    } else {
      fail(what.c_str(), path, ": member '", name, "' uses compression method ", method, " (stored or deflate only)");
    }
    out[name] = std::move(bytes);
    o += 46 + nlen + xlen + clen;
  }
  return out;
}

std::map<std::string, std::vector<uint8_t>> read_zip(const std::string& path, const std::string& what) {
  const auto f = read_file(path);
  return parse_zip(reinterpret_cast<const uint8_t*>(f.data()), f.size(), path, what);
}

}  // namespace evn
