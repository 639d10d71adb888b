#pragma once
// AEDAT 4.0 files built byte by byte for tests (the FlatBuffers written by hand): the IOHeader, an
// EVTS EventPacket, a FRME Frame, and a whole uncompressed file of events and frames.
#include <cstdint>
#include <string>
#include <vector>

namespace evn::test::aedat4 {

inline void put16(std::string& b, uint16_t v) { b.append(reinterpret_cast<const char*>(&v), 2); }
inline void put32(std::string& b, uint32_t v) { b.append(reinterpret_cast<const char*>(&v), 4); }
inline void put64(std::string& b, uint64_t v) { b.append(reinterpret_cast<const char*>(&v), 8); }

inline std::string io_header(int32_t compression, const std::string& xml) {
  std::string b;
  put32(b, 16);                                // root table at 16
  put16(b, 10); put16(b, 20); put16(b, 4); put16(b, 8); put16(b, 16);  // vtable at 4
  b.append(2, '\0');                           // pad to 16
  put32(b, 12);                                // table: soffset to the vtable (16 - 4)
  put32(b, static_cast<uint32_t>(compression));
  put64(b, static_cast<uint64_t>(-1));         // dataTablePosition
  put32(b, 4);                                 // infoNode: string at 32 + 4
  put32(b, static_cast<uint32_t>(xml.size()));
  b += xml;
  b.push_back('\0');
  return b;
}

struct Ev {
  int64_t t;
  int16_t x, y;
  bool p;
};

inline std::string event_packet(const std::vector<Ev>& evs) {
  std::string body;
  put32(body, 16);
  body += "EVTS";
  put16(body, 6); put16(body, 8); put16(body, 4);
  body.append(2, '\0');
  put32(body, 8);   // table at 16: soffset to the vtable at 8
  put32(body, 4);   // elements vector at 20 + 4
  put32(body, static_cast<uint32_t>(evs.size()));
  for (const Ev& e : evs) {
    put64(body, static_cast<uint64_t>(e.t));
    put16(body, static_cast<uint16_t>(e.x));
    put16(body, static_cast<uint16_t>(e.y));
    body.push_back(e.p ? 1 : 0);
    body.append(3, '\0');
  }
  std::string out;
  put32(out, static_cast<uint32_t>(body.size()));
  return out + body;
}

// A dv-processing Frame packet, FlatBuffer written by hand (size prefix, root offset, "FRME", a
// vtable of the 11 fields, the table, the pixel vector); `bad_pixels` claims one byte too many.
inline std::string frame_packet(int64_t t, int64_t soe, int64_t eoe, int8_t format, int16_t w, int16_t h,
                         const std::string& pixels, bool bad_pixels = false) {
  std::string b;
  put32(b, 40);  // root table at 40
  b += "FRME";
  put16(b, 26);  // vtable at 8: 4 + 2 x 11 bytes
  put16(b, 64);
  for (uint16_t off : {8, 16, 24, 32, 40, 48, 50, 52, 54, 56, 60}) put16(b, off);
  b.append(40 - b.size(), '\0');
  put32(b, 32);  // table at 40: soffset to the vtable at 8
  put32(b, 0);
  for (int64_t v : {t, t - 10, t + 10, soe, eoe}) put64(b, static_cast<uint64_t>(v));
  b.push_back(static_cast<char>(format));
  b.push_back('\0');
  put16(b, static_cast<uint16_t>(w));
  put16(b, static_cast<uint16_t>(h));
  put16(b, 0);
  put16(b, 0);
  b.append(2, '\0');
  put32(b, 4);  // pixels: vector at 100 + 4 = 104
  put32(b, static_cast<uint32_t>(pixels.size() + (bad_pixels ? 1 : 0)));
  b += pixels;
  std::string out;
  put32(out, static_cast<uint32_t>(b.size()));
  return out + b;
}

// An uncompressed file: a 346x260 DAVIS with events (stream 3) and frames (stream 4), the packets
// in the given order (each a payload from event_packet / frame_packet, tagged with its stream).
inline std::string file(const std::vector<std::pair<int, std::string>>& packets, int width = 346, int height = 260) {
  const std::string xml =
      "<dv version=\"2.0\"><node name=\"outInfo\" path=\"/\"><node name=\"3\" path=\"/3/\">"
      "<attr key=\"typeIdentifier\" type=\"string\">EVTS</attr><node name=\"info\" path=\"/3/info/\">"
      "<attr key=\"sizeX\" type=\"int\">" + std::to_string(width) + "</attr><attr key=\"sizeY\" type=\"int\">" +
      std::to_string(height) + "</attr></node></node>"
      "<node name=\"4\" path=\"/4/\"><attr key=\"typeIdentifier\" type=\"string\">FRME</attr></node></node></dv>";
  const std::string hd = io_header(0, xml);
  std::string f = "#!AER-DAT4.0\r\n";
  put32(f, static_cast<uint32_t>(hd.size()));
  f += hd;
  for (const auto& [sid, payload] : packets) {
    put32(f, static_cast<uint32_t>(sid));
    put32(f, static_cast<uint32_t>(payload.size()));
    f += payload;
  }
  return f;
}

}  // namespace evn::test::aedat4
