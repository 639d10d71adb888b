// Readers against the real camera files in ../shared/data/events (their README's statistics),
// written round trips, bad input, the voxel grid against its reference, pseudo-images and warps.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include <iterator>
#include "core/npy.h"
#include "core/parallel.h"
#include "core/rng.h"
#include "events/pseudo_image.h"
#include "events/readers.h"
#include "tests/common/test_util.h"
#include "events/voxel_grid.h"
#include "events/warp.h"

namespace evn::events {
namespace {

std::string shared(const std::string& name) { return test::shared_data("events", name); }
#define NEED_SHARED(var, name)                                                              \
  const std::string var = shared(name);                                                     \
  if (var.empty()) GTEST_SKIP() << "../shared/data/events/" << name << " not present (set EVN_SHARED_DIR)"

std::string tmp(const std::string& n) {
  return (std::filesystem::temp_directory_path() / ("evn_ev_" + std::to_string(::getpid()) + "_" + n)).string();
}

struct Ranges {
  int64_t tmin = INT64_MAX, tmax = INT64_MIN;
  int xmin = 1 << 30, xmax = -1, ymin = 1 << 30, ymax = -1;
};
Ranges ranges(const EventStream& e) {
  Ranges r;
  for (size_t i = 0; i < e.size(); ++i) {
    r.tmin = std::min(r.tmin, e.t[i]);
    r.tmax = std::max(r.tmax, e.t[i]);
    r.xmin = std::min<int>(r.xmin, e.x[i]);
    r.xmax = std::max<int>(r.xmax, e.x[i]);
    r.ymin = std::min<int>(r.ymin, e.y[i]);
    r.ymax = std::max<int>(r.ymax, e.y[i]);
  }
  return r;
}

TEST(Evt2, RealRecordingMatchesItsGoldenStatistics) {
  NEED_SHARED(path, "evt2_sample.raw");
  EventFileInfo info;
  DecodeStats st;
  const EventStream e = read_event_file(path, INT64_MIN, INT64_MAX, &info, &st);
  e.check(path);
  EXPECT_EQ(info.format, "evt2");
  EXPECT_EQ(info.header.at("evt"), "2.0");
  EXPECT_EQ(e.width, 640);
  EXPECT_EQ(e.height, 480);
  EXPECT_EQ(e.size(), 539481u);
  EXPECT_EQ(e.size() - e.count_positive(), 171626u);
  EXPECT_EQ(e.count_positive(), 367855u);
  EXPECT_EQ(st.time_high, 3126u);
  EXPECT_EQ(st.time_clamped, 0u);
  const Ranges r = ranges(e);
  EXPECT_EQ(r.tmin, 1317888);
  EXPECT_EQ(r.tmax, 1367888);
  EXPECT_EQ(r.xmin, 60);
  EXPECT_EQ(r.xmax, 599);
  EXPECT_EQ(r.ymin, 18);
  EXPECT_EQ(r.ymax, 475);
}

TEST(Evt3, RealRecordingMatchesItsReferenceDecode) {
  NEED_SHARED(path, "evt3_sample.raw");
  NEED_SHARED(ref_path, "evt3_sample_reference.npy");
  DecodeStats st;
  const EventStream e = read_event_file(path, INT64_MIN, INT64_MAX, nullptr, &st);
  e.check(path);
  EXPECT_EQ(e.width, 1280);
  EXPECT_EQ(e.height, 720);
  ASSERT_EQ(e.size(), 219596u);
  EXPECT_EQ(e.size() - e.count_positive(), 104064u);
  EXPECT_EQ(e.count_positive(), 115532u);
  const Ranges r = ranges(e);
  EXPECT_EQ(r.tmin, 11718656);  // Prophesee convention: TIME_HIGH wraps counted, TIME_LOW wraps not
  EXPECT_EQ(r.tmax, 11727457);
  EXPECT_EQ(r.xmax, 1279);
  EXPECT_EQ(r.ymax, 719);
  const NpyArray ref = npy_load(ref_path);
  ASSERT_EQ(ref.count(), 219596);
  const NpyField *ft = ref.field("t"), *fx = ref.field("x"), *fy = ref.field("y"), *fp = ref.field("p");
  ASSERT_TRUE(ft && fx && fy && fp);
  size_t bad = 0;
  for (size_t i = 0; i < e.size(); ++i) {
    const int64_t ri = static_cast<int64_t>(i);
    bad += e.x[i] != ref.get_int(ri, fx) || e.y[i] != ref.get_int(ri, fy) ||
           (e.p[i] > 0) != (ref.get_int(ri, fp) > 0) || ((e.t[i] - ref.get_int(ri, ft)) % 4096 + 4096) % 4096 != 0;
  }
  EXPECT_EQ(bad, 0u);
}

TEST(Dat, RealRecordingMatchesItsGoldenStatistics) {
  NEED_SHARED(path, "ncars_sample.dat");
  EventFileInfo info;
  const EventStream e = read_event_file(path, INT64_MIN, INT64_MAX, &info);
  e.check(path);
  EXPECT_EQ(info.header.at("Version"), "2");
  EXPECT_EQ(e.size(), 2009u);
  EXPECT_EQ(e.size() - e.count_positive(), 659u);
  EXPECT_EQ(e.count_positive(), 1350u);
  const Ranges r = ranges(e);
  EXPECT_EQ(r.tmin, 0);
  EXPECT_EQ(r.tmax, 99952);
  EXPECT_EQ(r.xmin, 0);
  EXPECT_EQ(r.xmax, 77);
  EXPECT_EQ(r.ymax, 41);
  EXPECT_EQ(info.geometry_source, "data");
}

TEST(Readers, StreamingChunksAndTimeWindowsEqualTheWholeRead) {
  NEED_SHARED(path, "evt2_sample.raw");
  const EventStream all = read_event_file(path);
  auto r = open_event_file(path);
  EventStream chunked;
  size_t calls = 0;
  while (r->read(chunked, 7777)) ++calls;
  EXPECT_GT(calls, 60u);
  ASSERT_EQ(chunked.size(), all.size());
  EXPECT_EQ(chunked.t, all.t);
  EXPECT_EQ(chunked.x, all.x);
  const EventStream win = read_event_file(path, 1330000, 1340000);
  const EventStream want = all.slice_time(1330000, 1340000);
  EXPECT_EQ(win.t, want.t);
  EXPECT_EQ(win.p, want.p);
  EXPECT_GT(win.size(), 1000u);
}

EventStream synthetic(size_t n, int w, int h, uint64_t seed) { return uniform_random_events(n, w, h, seed, 50); }

TEST(Writers, NpyEvt2AndEvt3RoundTrip) {
  const EventStream e = synthetic(5000, 346, 260, 1);
  const std::string a = tmp("rt.npy"), b = tmp("rt.raw");
  const std::string c = tmp("rt3.raw");
  write_npy_events(a, e);
  write_evt2(b, e);
  write_evt3(c, e);
  for (const std::string& p : {a, b, c}) {
    EventFileInfo info;
    const EventStream r = read_event_file(p, INT64_MIN, INT64_MAX, &info);
    EXPECT_EQ(r.t, e.t) << p;
    EXPECT_EQ(r.x, e.x) << p;
    EXPECT_EQ(r.y, e.y) << p;
    EXPECT_EQ(r.p, e.p) << p;
    std::filesystem::remove(p);
  }
  EXPECT_THROW(write_evt2("/nonexistent-dir/x.raw", e), Error);
}

// RAW time windows seek (EVT2: binary search on TIME_HIGH; EVT3: a TIME_HIGH index that counts the
// 16.8 s wraps) and must return exactly what decoding from the start and filtering returns:
// 60 s of events from t = 5 s, with a 20 s silent gap, so EVT3 wraps several times.
TEST(Readers, RawTimeWindowsSeekExactly) {
  EventStream e = uniform_random_events(120000, 320, 240, 11, 400);
  for (size_t i = 0; i < e.size(); ++i) e.t[i] += 5'000'000 + (i >= 60000 ? 20'000'000 : 0);
  const std::string p2 = tmp("seek2.raw"), p3 = tmp("seek3.raw");
  write_evt2(p2, e);
  write_evt3(p3, e);
  const int64_t tmid = e.t[60000];
  const std::vector<std::pair<int64_t, int64_t>> windows = {
      {0, 1'000'000},                   // before the first event
      {e.t.front(), e.t.front() + 1},   // the first timestamp only
      {6'000'000, 6'020'000},           // 20 ms early on
      {e.t[59999] - 100, tmid + 100},   // across the gap
      {tmid, tmid + 50'000},            // starts exactly at an event
      {e.t[110000], e.t.back()},        // late, excluding the last timestamp
      {e.t.back(), e.t.back() + 10},    // the last timestamp only
      {e.t.back() + 1, INT64_MAX},      // after the end
  };
  for (const std::string& p : {p2, p3}) {
    for (const auto& [a, b] : windows) {
      DecodeStats st;
      const EventStream r = read_event_file(p, a, b, nullptr, &st);
      const EventStream want = e.slice_index(e.lower_index(a), b == INT64_MAX ? e.size() : e.lower_index(b));
      ASSERT_EQ(r.size(), want.size()) << p << " [" << a << ", " << b << ")";
      EXPECT_EQ(r.t, want.t) << p;
      EXPECT_EQ(r.x, want.x) << p;
      EXPECT_EQ(r.y, want.y) << p;
      EXPECT_EQ(r.p, want.p) << p;
      // Of the ~230 k (EVT2) / ~350 k (EVT3) words, a seeking reader decodes a few thousand here.
      if (a == 6'000'000) {
        EXPECT_LT(st.words, 40000u) << p << ": the early window decoded too much";
      }
      if (a == e.t[110000]) {
        EXPECT_LT(st.words, 60000u) << p << ": the late window decoded from the start";
      }
    }
    std::filesystem::remove(p);
  }
  EventStream far = e;
  far.t[0] = int64_t{1} << 41;
  for (size_t i = 1; i < far.size(); ++i) far.t[i] = far.t[0] + i;
  EXPECT_THROW(write_evt3(tmp("far.raw"), far), Error);
}

TEST(Readers, TextAndPlainNpyLayouts) {
  const std::string p = tmp("events.txt");
  {
    std::ofstream f(p);
    f << "0.706715000 58 68 1\n0.706716 59 68 0\n\n0.8 1 2 1\n";
  }
  const EventStream e = read_event_file(p);
  ASSERT_EQ(e.size(), 3u);
  EXPECT_EQ(e.t[0], 706715);
  EXPECT_EQ(e.p[1], -1);
  EXPECT_EQ(e.width, 60);  // from the data
  {
    std::ofstream f(p);
    f << "0.5 1 2 1\n0.4 1 2 1\n";
  }
  EXPECT_THROW(read_event_file(p), Error);  // time going backwards names the line
  {
    std::ofstream f(p);
    f << "0.5 1 two 1\n";
  }
  EXPECT_THROW(read_event_file(p), Error);
  std::filesystem::remove(p);
  Tensor plain = Tensor::from({2, 4}, {10e-6f, 3, 4, 1, 20e-6f, 5, 6, 0});  // float t: seconds
  const std::string q = tmp("plain.npy");
  npy_save(q, plain);
  const EventStream n = read_event_file(q);
  ASSERT_EQ(n.size(), 2u);
  EXPECT_EQ(n.t[1], 20);
  EXPECT_EQ(n.x[1], 5);
  EXPECT_EQ(n.p[1], -1);
  npy_save(q, Tensor::from({2, 3}, {1, 2, 3, 4, 5, 6}));
  EXPECT_THROW(read_event_file(q), Error);
  std::filesystem::remove(q);
}

void write_bytes(const std::string& p, const std::string& header, const std::vector<uint8_t>& body) {
  std::ofstream f(p, std::ios::binary);
  f << header;
  f.write(reinterpret_cast<const char*>(body.data()), static_cast<std::streamsize>(body.size()));
}

TEST(Readers, BadAndUnusualInputNeverCrashes) {
  const std::string p = tmp("bad.raw");
  // EVT2 with TIME_HIGH, EXT_TRIGGER, OTHERS, CONTINUED, an unknown type and an out-of-range event.
  std::vector<uint32_t> w = {0x80000001u, 0xA0000000u, 0xE0000000u, 0xF0000000u, 0x30000000u,
                             (1u << 28) | (5u << 11) | 7u, (1u << 28) | (700u << 11) | 7u};
  std::vector<uint8_t> body(w.size() * 4);
  std::memcpy(body.data(), w.data(), body.size());
  write_bytes(p, "% evt 2.0\n% geometry 640x480\n% end\n", body);
  DecodeStats st;
  EventStream e = read_event_file(p, INT64_MIN, INT64_MAX, nullptr, &st);
  ASSERT_EQ(e.size(), 1u);
  EXPECT_EQ(e.t[0], 64);
  EXPECT_EQ(st.skipped_other, 3u);
  EXPECT_EQ(st.unknown, 1u);
  EXPECT_EQ(st.out_of_bounds, 1u);
  // Truncated last word: a clear error naming the offset.
  body.push_back(0x12);
  write_bytes(p, "% evt 2.0\n% geometry 640x480\n% end\n", body);
  try {
    read_event_file(p);
    FAIL();
  } catch (const Error& err) {
    EXPECT_NE(std::string(err.what()).find("truncated word at offset"), std::string::npos) << err.what();
  }
  // EVT3 with every word type, including 0xA and 0x7 that crash other decoders.
  std::vector<uint16_t> w3 = {0x8001, 0x6005, 0x0003, 0x2804, 0xA123, 0x7456, 0x3010, 0x4005, 0x50FF, 0xE000, 0xF000, 0x1000, 0x9000};
  std::vector<uint8_t> b3(w3.size() * 2);
  std::memcpy(b3.data(), w3.data(), b3.size());
  write_bytes(p, "% evt 3.0\n% geometry 1280x720\n% end\n", b3);
  e = read_event_file(p, INT64_MIN, INT64_MAX, nullptr, &st);
  EXPECT_EQ(e.size(), 1u + 2u + 8u);  // ADDR_X, VECT_12 (2 bits), VECT_8 (8 bits)
  EXPECT_EQ(e.t[0], 4096 + 5);
  EXPECT_EQ(e.x[1], 16);
  EXPECT_EQ(e.x[3], 28);  // VECT_8 starts after the 12 of VECT_12
  EXPECT_EQ(st.unknown, 2u);
  // Wrong magic / unknown encodings / missing files.
  write_bytes(p, "% evt 4.0\n", {});
  EXPECT_THROW(open_event_file(p), Error);
  EXPECT_THROW(open_event_file(tmp("missing.raw")), Error);
  const std::string d = tmp("bad.dat");
  write_bytes(d, "% Version 2\n", {1, 8});
  EXPECT_THROW(open_event_file(d), Error);
  write_bytes(d, "% Version 2\n", {0, 8, 1, 2, 3});
  EXPECT_THROW(read_event_file(d), Error);
  const std::string n = tmp("bad.npy");
  write_bytes(n, "\x93NUMPY\x01\x00\x10\x00{'descr': '<f4'", {});
  EXPECT_THROW(read_event_file(n), Error);
  for (const auto& f : {p, d, n}) std::filesystem::remove(f);
}

TEST(VoxelGrid, MatchesReferenceIntegerAndFloatCoordinates) {
  const EventStream e = synthetic(20000, 77, 53, 2);
  VoxelGridOptions o;
  VoxelGridStats st;
  const Tensor g = voxel_grid(e, o, &st);
  const Tensor ref = voxel_grid_reference(to_float(e), o);
  ASSERT_EQ(g.shape(), (Shape{17, 53, 77}));
  for (int64_t i = 0; i < g.numel(); ++i) ASSERT_NEAR(g[i], ref[i], 2e-4) << i;
  EXPECT_EQ(st.events, 20000);
  // Float coordinates: bilinear splat.
  WarpedEvents w = to_float(e);
  Rng rng(3);
  for (size_t i = 0; i < w.size(); ++i) {
    w.x[i] = static_cast<float>(std::min(76.99, w.x[i] + rng.uniform()));
    w.y[i] = static_cast<float>(std::min(52.99, w.y[i] + rng.uniform()));
  }
  const Tensor gf = voxel_grid(w, o), rf = voxel_grid_reference(w, o);
  for (int64_t i = 0; i < gf.numel(); ++i) ASSERT_NEAR(gf[i], rf[i], 2e-4) << i;
  // Normalised non-zero voxels: mean 0, unbiased std 1.
  double s = 0, q = 0;
  int64_t c = 0;
  for (int64_t i = 0; i < 16 * 53 * 77; ++i)
    if (g[i] != 0) {
      s += g[i];
      q += double(g[i]) * g[i];
      ++c;
    }
  EXPECT_NEAR(s / c, 0, 1e-5);
  EXPECT_NEAR((q - s * s / c) / (c - 1), 1, 1e-4);
}

TEST(VoxelGrid, SplatMassTimeNormalisationAndGuards) {
  EventStream e;
  e.width = 8;
  e.height = 8;
  e.push(1, 2, 100, 1);
  e.push(1, 2, 150, -1);
  e.push(3, 4, 200, 1);
  VoxelGridOptions o;
  o.bins = 5;
  o.normalise = false;
  const Tensor g = voxel_grid(e, o);
  // First/last normalisation: t_norm = 4 (t - 100) / 100 -> 0, 2, 4.
  EXPECT_FLOAT_EQ(g[(0 * 8 + 2) * 8 + 1], 1.f);
  EXPECT_FLOAT_EQ(g[(2 * 64) + 2 * 8 + 1], -1.f);
  EXPECT_FLOAT_EQ(g[(4 * 64) + 4 * 8 + 3], 1.f);
  EXPECT_FLOAT_EQ(g[5 * 64 + 2 * 8 + 1], 1.f);  // mask
  EXPECT_FLOAT_EQ(g[5 * 64 + 0], 0.f);
  o.time = TimeNormalisation::kWindow;
  o.t0 = 100;
  o.t1 = 300;  // t_norm = 4 (t - 100) / 200 -> 0, 1, 2
  const Tensor gw = voxel_grid(e, o);
  EXPECT_FLOAT_EQ(gw[1 * 64 + 2 * 8 + 1], -1.f);
  EXPECT_FLOAT_EQ(gw[2 * 64 + 4 * 8 + 3], 1.f);
  // 0 events, 1 event, equal timestamps: no division by zero.
  VoxelGridOptions d;
  EventStream none;
  none.width = 8;
  none.height = 8;
  const Tensor g0 = voxel_grid(none, d);
  for (int64_t i = 0; i < g0.numel(); ++i) EXPECT_EQ(g0[i], 0.f);
  EventStream same = none;
  same.push(1, 1, 5, 1);
  same.push(2, 1, 5, -1);
  const Tensor g1 = voxel_grid(same, d);
  for (int64_t i = 0; i < g1.numel(); ++i) EXPECT_TRUE(std::isfinite(g1[i]));
  EXPECT_NE(g1[1 * 8 + 1], 0.f);  // bin 0
  EventStream out = none;
  out.push(9, 1, 5, 1);
  EXPECT_THROW(voxel_grid(out, d), Error);
}

// The integer path checks bounds and time order inside the splat; every position must still be
// caught (first event, inside a block, at bin edges, in the last bin) and named in the message.
TEST(VoxelGrid, RejectsBadEventsAnywhere) {
  const EventStream base = synthetic(5000, 64, 48, 9);
  for (size_t at : {size_t{0}, size_t{1}, size_t{255}, size_t{256}, size_t{2500}, size_t{4998}, size_t{4999}}) {
    for (int kind = 0; kind < 3; ++kind) {
      EventStream e = base;
      if (kind == 0) e.x[at] = 64;
      if (kind == 1) e.y[at] = 48;
      if (kind == 2) {
        if (at == 0) continue;
        e.t[at] = e.t[at - 1] - 1;
      }
      try {
        voxel_grid(e, VoxelGridOptions());
        ADD_FAILURE() << "accepted a bad event (kind " << kind << ") at " << at;
      } catch (const Error& err) {
        const std::string m = err.what();
        EXPECT_NE(m.find("event " + std::to_string(at)), std::string::npos) << m;
        EXPECT_NE(m.find(kind == 2 ? "backwards" : "outside"), std::string::npos) << m;
      }
    }
  }
  VoxelGridOptions w;
  w.time = TimeNormalisation::kWindow;
  w.t0 = base.t.front() + 1;
  w.t1 = base.t.back() + 1;
  EXPECT_THROW(voxel_grid(base, w), Error);  // the first event precedes the window
  w.t0 = base.t.front();
  w.t1 = base.t.back();
  EXPECT_THROW(voxel_grid(base, w), Error);  // the last event is not before t1
  w.t1 = base.t.back() + 1;
  EXPECT_NO_THROW(voxel_grid(base, w));
}

TEST(VoxelGrid, ActiveTilesAndDeterminismAcrossThreads) {
  EventStream e = synthetic(3000, 64, 48, 4);
  // Keep events in the left half only: the right tiles are inactive.
  EventStream half;
  half.width = 64;
  half.height = 48;
  for (size_t i = 0; i < e.size(); ++i)
    if (e.x[i] < 24) half.push(e.x[i], e.y[i], e.t[i], e.p[i]);
  VoxelGridStats st;
  set_num_threads(1);
  const Tensor a = voxel_grid(half, VoxelGridOptions{}, &st);
  set_num_threads(2);
  const Tensor b = voxel_grid(half, VoxelGridOptions{});
  set_num_threads(0);
  for (int64_t i = 0; i < a.numel(); ++i) ASSERT_EQ(a[i], b[i]);
  EXPECT_EQ(st.tiles_x, 8);
  EXPECT_EQ(st.tiles_y, 6);
  for (int32_t t : st.active_tiles) EXPECT_LT(t % 8, 3);
  EXPECT_EQ(st.active_tiles.size(), 18u);
  EXPECT_NEAR(st.active_tile_fraction, 18.0 / 48, 1e-12);
}

TEST(PseudoImage, LatestPolarityCountsAndTimeSurface) {
  EventStream e;
  e.width = 4;
  e.height = 3;
  e.push(1, 1, 10, 1);
  e.push(1, 1, 20, -1);
  e.push(2, 0, 30, 1);
  const auto img = latest_polarity_bgr(e);
  EXPECT_EQ(img[(1 * 4 + 1) * 3 + 0], 255);  // latest was negative: blue
  EXPECT_EQ(img[(0 * 4 + 2) * 3 + 2], 128);  // positive: dark red
  EXPECT_EQ(img[(0 * 4 + 2) * 3 + 1], 0);
  const Tensor c = count_image(e);
  EXPECT_EQ(c[0 * 12 + 5], 1.f);
  EXPECT_EQ(c[1 * 12 + 5], 1.f);
  const Tensor s = time_surface(e, 10.0);
  EXPECT_FLOAT_EQ(s[12 + 2], 1.f);
  EXPECT_NEAR(s[0 * 12 + 5], std::exp(-1.0), 1e-6);
}

TEST(Warp, HomographyMovesAndDropsEvents) {
  EventStream e;
  e.width = 10;
  e.height = 10;
  e.push(1, 1, 0, 1);
  e.push(8, 8, 1, -1);
  const std::array<double, 9> shift = {1, 0, 1.5, 0, 1, -0.25, 0, 0, 1};
  WarpStats st;
  const WarpedEvents w = warp_events(e, shift, 10, 10, &st);
  ASSERT_EQ(w.size(), 2u);
  EXPECT_FLOAT_EQ(w.x[0], 2.5f);
  EXPECT_FLOAT_EQ(w.y[0], 0.75f);
  const std::array<double, 9> big = {1, 0, 2, 0, 1, 0, 0, 0, 1};
  const WarpedEvents d = warp_events(e, big, 10, 10, &st);
  EXPECT_EQ(st.dropped, 1u);  // 8 + 2 leaves the 10-pixel sensor
  EXPECT_EQ(d.size(), 1u);
  std::array<double, 9> nan = shift;
  nan[0] = std::nan("");
  EXPECT_THROW(warp_events(e, nan, 10, 10), Error);
  std::vector<float> mx(100), my(100);
  for (int y = 0; y < 10; ++y)
    for (int x = 0; x < 10; ++x) {
      mx[y * 10 + x] = x * 0.5f;
      my[y * 10 + x] = y * 0.5f;
    }
  const WarpedEvents r = remap_events(e, mx, my, 5, 5);
  ASSERT_EQ(r.size(), 2u);
  EXPECT_FLOAT_EQ(r.x[1], 4.f);
}

TEST(Warp, RemapBorderNaNAndBackToPixels) {
  EventStream e;
  e.width = 4;
  e.height = 1;
  for (uint16_t x = 0; x < 4; ++x) e.push(x, 0, x, x % 2 ? 1 : -1);
  // raw x -> 0.2, 2.9 (inside W - 1 = 3), 3.5 (inside W but not W - 1), NaN (does not undistort)
  const std::vector<float> mx = {0.2f, 2.9f, 3.5f, NAN}, my = {0.f, 0.f, 0.f, 0.f};
  WarpStats st;
  const WarpedEvents a = remap_events(e, mx, my, 4, 4, &st);  // default: a hair inside W
  EXPECT_EQ(a.size(), 3u);
  EXPECT_EQ(st.dropped, 1u);
  const WarpedEvents b = remap_events(e, mx, my, 4, 4, &st, 1.0);  // EI-Nexus: x' < W - 1
  ASSERT_EQ(b.size(), 2u);
  EXPECT_EQ(b.t[1], 1);
  EXPECT_THROW(remap_events(e, mx, my, 4, 4, nullptr, -1.0), Error);
  const EventStream px = to_pixels(a);
  ASSERT_EQ(px.size(), 3u);
  EXPECT_EQ(px.x[0], 0);
  EXPECT_EQ(px.x[1], 2);  // 2.9 truncates
  EXPECT_EQ(px.x[2], 3);
  EXPECT_EQ(px.p[1], 1);
  WarpedEvents bad = a;
  bad.x[0] = -0.5f;
  EXPECT_THROW(to_pixels(bad), Error);
}

}  // namespace
}  // namespace evn::events

namespace evn::events {
namespace {

void be32(std::string& b, uint32_t v) {
  for (int s = 24; s >= 0; s -= 8) b.push_back(static_cast<char>((v >> s) & 0xFF));
}

TEST(Aedat2, DavisRecordsWithFlipAndSkippedTypes) {
  std::string f = "#!AER-DAT2.0\r\n# This is a raw AE data file created by jAER, DAVIS240C\r\n";
  auto dvs = [](uint32_t x, uint32_t y, bool on) { return (y << 22) | (x << 12) | (on ? 1u << 11 : 0u); };
  be32(f, dvs(10, 0, true));
  be32(f, 1000);
  be32(f, 1u << 31 | 5);  // APS sample: skipped
  be32(f, 1001);
  be32(f, dvs(239, 179, false));
  be32(f, 1002);
  const std::string p = tmp("a2.aedat");
  std::ofstream(p, std::ios::binary) << f;
  DecodeStats st;
  EventFileInfo info;
  const EventStream e = read_event_file(p, INT64_MIN, INT64_MAX, &info, &st);
  ASSERT_EQ(e.size(), 2u);
  EXPECT_EQ(info.format, "aedat2");
  EXPECT_EQ(e.width, 240);
  EXPECT_EQ(e.y[0], 179);  // y from the bottom: flipped
  EXPECT_EQ(e.x[1], 239);
  EXPECT_EQ(e.y[1], 0);
  EXPECT_EQ(e.p[1], -1);
  EXPECT_EQ(e.t[1], 1002);
  EXPECT_EQ(st.skipped_other, 1u);
  f.pop_back();
  std::ofstream(p, std::ios::binary | std::ios::trunc) << f;
  EXPECT_THROW(read_event_file(p), Error);  // truncated record
  std::filesystem::remove(p);
}

// A stored (uncompressed) zip written by hand, and a deflated one via zlib.
std::string zip(const std::vector<std::pair<std::string, std::string>>& files) {
  std::string out, cd;
  auto le16 = [](std::string& b, uint32_t v) { b.push_back(char(v & 0xFF)); b.push_back(char((v >> 8) & 0xFF)); };
  auto le32 = [&](std::string& b, uint32_t v) { le16(b, v & 0xFFFF); le16(b, v >> 16); };
  for (const auto& [name, data] : files) {
    const uint32_t off = static_cast<uint32_t>(out.size());
    le32(out, 0x04034b50); le16(out, 20); le16(out, 0); le16(out, 0); le16(out, 0); le16(out, 0);
    le32(out, 0); le32(out, static_cast<uint32_t>(data.size())); le32(out, static_cast<uint32_t>(data.size()));
    le16(out, static_cast<uint32_t>(name.size())); le16(out, 0);
    out += name + data;
    le32(cd, 0x02014b50); le16(cd, 20); le16(cd, 20); le16(cd, 0); le16(cd, 0); le16(cd, 0); le16(cd, 0);
    le32(cd, 0); le32(cd, static_cast<uint32_t>(data.size())); le32(cd, static_cast<uint32_t>(data.size()));
    le16(cd, static_cast<uint32_t>(name.size())); le16(cd, 0); le16(cd, 0); le16(cd, 0); le16(cd, 0); le32(cd, 0);
    le32(cd, off);
    cd += name;
  }
  const uint32_t cdo = static_cast<uint32_t>(out.size());
  out += cd;
  le32(out, 0x06054b50); le16(out, 0); le16(out, 0);
  le16(out, static_cast<uint32_t>(files.size())); le16(out, static_cast<uint32_t>(files.size()));
  le32(out, static_cast<uint32_t>(cd.size())); le32(out, cdo); le16(out, 0);
  return out;
}

std::string npy_bytes(const Tensor& t) {
  const std::string p = tmp("member.npy");
  npy_save(p, t);
  std::ifstream f(p, std::ios::binary);
  std::string s((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  std::filesystem::remove(p);
  return s;
}

TEST(Npz, ColumnsAndSingleArrayMembers) {
  const std::string p = tmp("ev.npz");
  std::ofstream(p, std::ios::binary) << zip({{"t.npy", npy_bytes(Tensor::from({3}, {1e-6f, 2e-6f, 3e-6f}))},
                                             {"x.npy", npy_bytes(Tensor::from({3}, {1, 2, 3}))},
                                             {"y.npy", npy_bytes(Tensor::from({3}, {4, 5, 6}))},
                                             {"p.npy", npy_bytes(Tensor::from({3}, {1, 0, 1}))}});
  EventStream e = read_event_file(p);
  ASSERT_EQ(e.size(), 3u);
  EXPECT_EQ(e.t[2], 3);
  EXPECT_EQ(e.y[1], 5);
  EXPECT_EQ(e.p[1], -1);
  std::ofstream(p, std::ios::binary | std::ios::trunc) << zip({{"events.npy", npy_bytes(Tensor::from({1, 4}, {5e-6f, 7, 8, 1}))}});
  e = read_event_file(p);
  ASSERT_EQ(e.size(), 1u);
  EXPECT_EQ(e.x[0], 7);
  std::ofstream(p, std::ios::binary | std::ios::trunc) << "PK\x03\x04 not really a zip";
  EXPECT_THROW(read_event_file(p), Error);
  std::filesystem::remove(p);
}

}  // namespace
}  // namespace evn::events
