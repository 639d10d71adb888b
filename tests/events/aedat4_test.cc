// AEDAT 4.0: the real DVXplorer recording, and hand-built files (FlatBuffers written byte by byte,
// LZ4 / ZSTD / uncompressed packets) including broken ones.
#include <gtest/gtest.h>
#include <lz4frame.h>
#include <unistd.h>
#include <zstd.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include "events/aedat4_frames.h"
#include "events/readers.h"
#include "tests/common/aedat4_writer.h"
#include "tests/common/test_util.h"

namespace evn::events {
namespace {
using namespace evn::test::aedat4;

std::string shared(const std::string& name) { return test::shared_data("events", name); }
std::string tmp(const std::string& n) {
  return (std::filesystem::temp_directory_path() / ("evn_a4_" + std::to_string(::getpid()) + "_" + n)).string();
}

TEST(Aedat4, RealRecordingDecodes) {
  const std::string p = shared("aedat4_sample.aedat4");
  if (p.empty()) GTEST_SKIP() << "../shared/data/events/aedat4_sample.aedat4 not present (set EVN_SHARED_DIR)";
  EventFileInfo info;
  DecodeStats st;
  const EventStream e = read_event_file(p, INT64_MIN, INT64_MAX, &info, &st);
  e.check(p);
  EXPECT_EQ(info.format, "aedat4");
  EXPECT_EQ(e.width, 320);
  EXPECT_EQ(e.height, 240);
  EXPECT_EQ(info.header.at("compression"), "1");  // LZ4
  EXPECT_EQ(info.header.at("tsOffset"), "1605507430438338");
  // Counted with this reader (the README asks us to count and state it): 111,954 events.
  EXPECT_EQ(e.size(), 111954u);
  EXPECT_EQ(e.count_positive(), 55023u);
  EXPECT_EQ(e.t.front(), 1605537493718345);  // absolute microseconds as stored
  EXPECT_EQ(e.t.back(), 1605537494308262);
  EXPECT_EQ(st.skipped_other, 59u);  // IMU and trigger packets
  EXPECT_EQ(st.time_clamped, 0u);
}




std::string compress(const std::string& raw, int compression) {
  if (compression == 0) return raw;
  std::string out;
  if (compression == 1) {
    out.resize(LZ4F_compressFrameBound(raw.size(), nullptr));
    out.resize(LZ4F_compressFrame(out.data(), out.size(), raw.data(), raw.size(), nullptr));
  } else {
    out.resize(ZSTD_compressBound(raw.size()));
    out.resize(ZSTD_compress(out.data(), out.size(), raw.data(), raw.size(), 3));
  }
  return out;
}

std::string make_file(int compression, const std::vector<std::vector<Ev>>& packets) {
  const std::string xml =
      "<dv version=\"2.0\"><node name=\"outInfo\" path=\"/\"><node name=\"3\" path=\"/3/\">"
      "<attr key=\"typeIdentifier\" type=\"string\">EVTS</attr><node name=\"info\" path=\"/3/info/\">"
      "<attr key=\"sizeX\" type=\"int\">64</attr><attr key=\"sizeY\" type=\"int\">48</attr></node></node></node></dv>";
  const std::string h = io_header(compression, xml);
  std::string f = "#!AER-DAT4.0\r\n";
  put32(f, static_cast<uint32_t>(h.size()));
  f += h;
  for (size_t k = 0; k < packets.size(); ++k) {
    const std::string payload = compress(event_packet(packets[k]), compression);
    put32(f, k == 1 ? 7u : 3u);  // the second packet belongs to another stream and is skipped
    put32(f, static_cast<uint32_t>(payload.size()));
    f += payload;
  }
  return f;
}

TEST(Aedat4, HandBuiltFilesAllCompressions) {
  const std::vector<std::vector<Ev>> packets = {{{100, 1, 2, true}, {105, 63, 47, false}}, {{1, 1, 1, true}}, {{110, 5, 6, false}, {120, 70, 1, true}}};
  for (int c : {0, 1, 3}) {
    const std::string p = tmp("c" + std::to_string(c) + ".aedat4");
    std::ofstream(p, std::ios::binary) << make_file(c, packets);
    DecodeStats st;
    const EventStream e = read_event_file(p, INT64_MIN, INT64_MAX, nullptr, &st);
    ASSERT_EQ(e.size(), 3u) << "compression " << c;
    EXPECT_EQ(e.t, (std::vector<int64_t>{100, 105, 110}));
    EXPECT_EQ(e.x[1], 63);
    EXPECT_EQ(e.p[2], -1);
    EXPECT_EQ(st.skipped_other, 1u);
    EXPECT_EQ(st.out_of_bounds, 1u);  // x = 70 on a 64-wide sensor
    std::filesystem::remove(p);
  }
}

TEST(Aedat4, BrokenFilesGiveClearErrors) {
  const std::string good = make_file(1, {{{100, 1, 2, true}}});
  const std::string p = tmp("bad.aedat4");
  auto expect = [&](const std::string& bytes, const char* needle) {
    std::ofstream(p, std::ios::binary | std::ios::trunc) << bytes;
    try {
      read_event_file(p);
      ADD_FAILURE() << "no error, expected " << needle;
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  expect(good.substr(0, good.size() - 3), "truncated packet");
  std::string bad_size = good;
  const int32_t huge = 1 << 28;
  std::memcpy(&bad_size[14], &huge, 4);
  expect(bad_size, "header size 268435456 at offset 14 is invalid");
  std::string short_hdr = good;
  const int32_t big = 1 << 20;
  std::memcpy(&short_hdr[14], &big, 4);
  expect(short_hdr, "truncated header");

  std::string no_ev = good;
  const size_t at = no_ev.find(">EVTS<");
  no_ev.replace(at, 6, ">IMUS<");
  expect(no_ev, "no events stream");
  std::filesystem::remove(p);
}

// One corrupted LZ4 packet among good ones: its events are lost, every other packet's are kept,
// and the stats name the packet's offset; the same for ZSTD and for a payload that decompresses
// but does not parse as an EventPacket.
TEST(Aedat4, CorruptedPacketIsSkippedAndCounted) {
  for (int compression : {1, 3}) {  // LZ4, ZSTD (the header's CompressionType values)
    const std::vector<std::vector<Ev>> packets = {{{100, 1, 2, true}, {110, 3, 4, false}},
                                                  {{120, 5, 5, true}},  // another stream: skipped
                                                  {{200, 6, 7, true}, {210, 8, 9, true}},
                                                  {{300, 10, 11, false}}};
    std::string f = make_file(compression, packets);
    // Locate packet 2 (the third): walk the framing after the header.
    uint32_t hs;
    std::memcpy(&hs, &f[14], 4);
    size_t pos = 18 + hs, third = 0;
    for (int k = 0; k < 3; ++k) {
      uint32_t sz;
      std::memcpy(&sz, &f[pos + 4], 4);
      if (k == 2) third = pos;
      pos += 8 + sz;
    }
    uint32_t sz;
    std::memcpy(&sz, &f[third + 4], 4);
    for (size_t i = third + 8 + 4; i < third + 8 + sz - 4; ++i) f[i] = static_cast<char>(f[i] ^ 0xA5);  // wreck the payload
    const std::string p = tmp("corrupt.aedat4");
    std::ofstream(p, std::ios::binary | std::ios::trunc) << f;
    DecodeStats st;
    const EventStream e = read_event_file(p, INT64_MIN, INT64_MAX, nullptr, &st);
    ASSERT_EQ(e.size(), 3u) << "compression " << compression;  // packets 0 and 3 survive
    EXPECT_EQ(e.t, (std::vector<int64_t>{100, 110, 300}));
    EXPECT_EQ(st.bad_packets, 1u);
    ASSERT_EQ(st.bad_packet_offsets.size(), 1u);
    EXPECT_EQ(st.bad_packet_offsets[0].first, third);
    EXPECT_NE(st.bad_packet_offsets[0].second.find("offset " + std::to_string(third)), std::string::npos)
        << st.bad_packet_offsets[0].second;
    std::filesystem::remove(p);
  }
  // Uncompressed: a packet claiming more events than it holds is a parse failure, skipped too.
  std::string f = make_file(0, {{{100, 1, 2, true}}, {{5, 1, 1, true}}, {{200, 2, 3, true}}, {{300, 4, 5, true}}});
  uint32_t hs;
  std::memcpy(&hs, &f[14], 4);
  size_t pos = 18 + hs;
  for (int k = 0; k < 2; ++k) {
    uint32_t sz;
    std::memcpy(&sz, &f[pos + 4], 4);
    pos += 8 + sz;
  }
  const uint32_t lots = 1u << 30;
  std::memcpy(&f[pos + 8 + 24], &lots, 4);  // the elements vector's count of packet 2
  const std::string p = tmp("claims.aedat4");
  std::ofstream(p, std::ios::binary | std::ios::trunc) << f;
  DecodeStats st;
  const EventStream e = read_event_file(p, INT64_MIN, INT64_MAX, nullptr, &st);
  EXPECT_EQ(e.t, (std::vector<int64_t>{100, 300}));
  EXPECT_EQ(st.bad_packets, 1u);
  std::filesystem::remove(p);
}

}  // namespace
}  // namespace evn::events

namespace evn::events {
namespace {
using namespace evn::test::aedat4;


std::string file_with_frames(int compression, bool bad = false) {
  const std::string xml =
      "<dv version=\"2.0\"><node name=\"outInfo\" path=\"/\"><node name=\"3\" path=\"/3/\">"
      "<attr key=\"typeIdentifier\" type=\"string\">EVTS</attr><node name=\"info\" path=\"/3/info/\">"
      "<attr key=\"sizeX\" type=\"int\">4</attr><attr key=\"sizeY\" type=\"int\">3</attr></node></node>"
      "<node name=\"4\" path=\"/4/\"><attr key=\"typeIdentifier\" type=\"string\">FRME</attr></node></node></dv>";
  const std::string hd = io_header(compression, xml);
  std::string f = "#!AER-DAT4.0\r\n";
  put32(f, static_cast<uint32_t>(hd.size()));
  f += hd;
  std::string grey, bgr;
  for (int i = 0; i < 12; ++i) grey.push_back(static_cast<char>(10 * i));
  for (int i = 0; i < 12; ++i) bgr += std::string{static_cast<char>(i), static_cast<char>(100), static_cast<char>(200)};
  auto packet = [&](uint32_t sid, const std::string& raw) {
    const std::string p = compress(raw, compression);
    put32(f, sid);
    put32(f, static_cast<uint32_t>(p.size()));
    f += p;
  };
  packet(3, event_packet({{1000, 1, 2, true}, {1500, 3, 2, false}}));
  packet(4, frame_packet(2000, 1990, 2010, 0, 4, 3, grey));
  packet(3, event_packet({{2500, 0, 0, true}}));
  packet(4, frame_packet(3000, 2900, 3100, 16, 4, 3, bgr, bad));
  return f;
}

TEST(Aedat4Frames, FramesStreamBesideTheEvents) {
  for (int c : {0, 1, 3}) {
    const std::string p = tmp("frames" + std::to_string(c) + ".aedat4");
    std::ofstream(p, std::ios::binary) << file_with_frames(c);
    EXPECT_TRUE(aedat4_has_frames(p));
    const std::vector<Aedat4FrameInfo> fr = aedat4_frames(p);
    ASSERT_EQ(fr.size(), 2u) << "compression " << c;
    EXPECT_EQ(fr[0].t_us, 2000);
    EXPECT_EQ(fr[0].exposure_start_us, 1990);
    EXPECT_EQ(fr[0].exposure_end_us, 2010);
    EXPECT_EQ(fr[1].t_us, 3000);
    EXPECT_EQ(fr[1].format, 16);
    EXPECT_EQ(fr[1].width, 4);
    EXPECT_EQ(fr[1].height, 3);
    const std::vector<uint8_t> g0 = aedat4_frame_gray(p, fr[0]), g1 = aedat4_frame_gray(p, fr[1]);
    ASSERT_EQ(g0.size(), 12u);
    EXPECT_EQ(g0[5], 50);
    // BGR (i, 100, 200): (114 i + 587 x 100 + 299 x 200 + 500) / 1000.
    for (int i = 0; i < 12; ++i) EXPECT_EQ(g1[static_cast<size_t>(i)], (114 * i + 58700 + 59800 + 500) / 1000) << i;
    // The events stream reads as before; the frame packets are other streams' packets.
    DecodeStats st;
    const EventStream e = read_event_file(p, INT64_MIN, INT64_MAX, nullptr, &st);
    EXPECT_EQ(e.t, (std::vector<int64_t>{1000, 1500, 2500}));
    EXPECT_EQ(st.skipped_other, 2u);
    std::filesystem::remove(p);
  }
  const std::string bad = tmp("badframe.aedat4");
  std::ofstream(bad, std::ios::binary) << file_with_frames(0, true);
  try {
    aedat4_frames(bad);
    ADD_FAILURE() << "a frame claiming more pixel bytes than 4x3 must throw";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("pixel bytes, expected 4x3x3"), std::string::npos) << e.what();
  }
  std::filesystem::remove(bad);
  const std::string none = tmp("noframes.aedat4");
  std::ofstream(none, std::ios::binary) << make_file(0, {{{100, 1, 2, true}}});
  EXPECT_FALSE(aedat4_has_frames(none));
  EXPECT_THROW(aedat4_frames(none), Error);
  std::filesystem::remove(none);
}

}  // namespace
}  // namespace evn::events
