// HDF5 event files written through the HDF5 API in the exact DSEC, TUM-VIE and MVSEC layouts
// (compressed and not), read back, windowed with ms_to_idx, and broken on purpose.
#include <gtest/gtest.h>
#include <H5PLpublic.h>
#include <hdf5.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <thread>
#include <filesystem>

#include "core/error.h"
#include "core/rng.h"
#include "events/hdf5_events.h"
#include "events/readers.h"

namespace evn::events {
namespace {

std::string tmp(const std::string& n) {
  return (std::filesystem::temp_directory_path() / ("evn_h5_" + std::to_string(::getpid()) + "_" + n)).string();
}

EventStream synthetic(size_t n, int w, int h, uint64_t seed) { return uniform_random_events(n, w, h, seed, 40); }

template <class T>
void dataset(hid_t f, const char* name, hid_t type, const std::vector<T>& v, bool blosc, std::vector<hsize_t> dims = {}) {
  if (dims.empty()) dims = {v.size()};
  hid_t sp = H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr);
  hid_t dcpl = H5Pcreate(H5P_DATASET_CREATE);
  if (blosc && !v.empty()) {
    std::vector<hsize_t> ch = dims;
    ch[0] = std::min<hsize_t>(dims[0], 1000);
    H5Pset_chunk(dcpl, static_cast<int>(ch.size()), ch.data());
    const unsigned cd[7] = {0, 0, 0, 0, 5, 1, 5};
    H5Pset_filter(dcpl, 32001, H5Z_FLAG_OPTIONAL, 7, cd);
  }
  hid_t ds = H5Dcreate2(f, name, type, sp, H5P_DEFAULT, dcpl, H5P_DEFAULT);
  ASSERT_GE(ds, 0) << name;
  if (!v.empty()) {
    ASSERT_GE(H5Dwrite(ds, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()), 0);
  }
  H5Dclose(ds);
  H5Pclose(dcpl);
  H5Sclose(sp);
}

// DSEC: u32 relative t, t_offset, ms_to_idx, Blosc/ZSTD. t_offset as DSEC writes it: a
// 0-dimensional int64 (h5py's np.int64(...)); scalar_offset false writes a one-element array.
void write_dsec(const std::string& path, const EventStream& e, int64_t t_offset, bool blosc, bool scalar_offset = true) {
  hid_t f = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  H5Gclose(H5Gcreate2(f, "/events", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
  std::vector<uint32_t> t;
  std::vector<uint8_t> p;
  for (size_t i = 0; i < e.size(); ++i) {
    t.push_back(static_cast<uint32_t>(e.t[i]));
    p.push_back(e.p[i] > 0);
  }
  dataset(f, "/events/x", H5T_NATIVE_UINT16, e.x, blosc);
  dataset(f, "/events/y", H5T_NATIVE_UINT16, e.y, blosc);
  dataset(f, "/events/t", H5T_NATIVE_UINT32, t, blosc);
  dataset(f, "/events/p", H5T_NATIVE_UINT8, p, blosc);
  std::vector<uint64_t> ms;
  size_t i = 0;
  for (int64_t k = 0; k <= e.t.back() / 1000 + 1; ++k) {
    while (i < e.size() && e.t[i] < k * 1000) ++i;
    ms.push_back(i);
  }
  dataset(f, "/ms_to_idx", H5T_NATIVE_UINT64, ms, false);
  if (scalar_offset) {
    hid_t sp = H5Screate(H5S_SCALAR);
    hid_t ds = H5Dcreate2(f, "/t_offset", H5T_STD_I64LE, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    EXPECT_GE(H5Dwrite(ds, H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, &t_offset), 0);
    H5Dclose(ds);
    H5Sclose(sp);
  } else {
    dataset(f, "/t_offset", H5T_NATIVE_INT64, std::vector<int64_t>{t_offset}, false);
  }
  H5Fclose(f);
}

TEST(Hdf5, DsecTOffsetScalarOrOneElementAndBadShapes) {
  const EventStream e = synthetic(3000, 64, 48, 3);
  for (bool scalar : {true, false}) {
    const std::string p = tmp(scalar ? "dsec_scalar.h5" : "dsec_array.h5");
    write_dsec(p, e, 7'000'123, false, scalar);
    EventFileInfo info;
    const EventStream r = read_event_file(p, INT64_MIN, INT64_MAX, &info);
    EXPECT_EQ(info.format, "dsec-h5");
    ASSERT_EQ(r.size(), e.size());
    for (size_t i = 0; i < e.size(); ++i) ASSERT_EQ(r.t[i], e.t[i] + 7'000'123) << (scalar ? "scalar " : "array ") << i;
    const EventStream w = read_event_file(p, 7'000'123 + 1000, 7'000'123 + 5000);
    EXPECT_EQ(w.t, r.slice_time(7'000'123 + 1000, 7'000'123 + 5000).t);
    std::filesystem::remove(p);
  }
  // Two offsets cannot be one: the error names the file, the dataset and its shape.
  const std::string bad = tmp("dsec_bad_offset.h5");
  write_dsec(bad, e, 0, false, false);
  hid_t f = H5Fopen(bad.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
  H5Ldelete(f, "/t_offset", H5P_DEFAULT);
  dataset(f, "/t_offset", H5T_NATIVE_INT64, std::vector<int64_t>{1, 2}, false);
  H5Fclose(f);
  try {
    read_event_file(bad);
    FAIL() << "no error";
  } catch (const Error& err) {
    EXPECT_NE(std::string(err.what()).find("dataset '/t_offset' has shape [2], expected a scalar or one element"), std::string::npos)
        << err.what();
    EXPECT_NE(std::string(err.what()).find(bad), std::string::npos) << err.what();
  }
  std::filesystem::remove(bad);
}

TEST(Hdf5, DsecLayoutBloscCompressedWithOffsetAndWindows) {
  if (H5Zfilter_avail(32001) <= 0) GTEST_SKIP() << "Blosc HDF5 plugin not installed (hdf5-filter-plugin-blosc-serial)";
  const EventStream e = synthetic(20000, 640, 480, 1);
  const std::string p = tmp("dsec.h5");
  write_dsec(p, e, 5000000, true);
  EventFileInfo info;
  const EventStream r = read_event_file(p, INT64_MIN, INT64_MAX, &info);
  EXPECT_EQ(info.format, "dsec-h5");
  ASSERT_EQ(r.size(), e.size());
  for (size_t i = 0; i < e.size(); ++i) {
    ASSERT_EQ(r.t[i], e.t[i] + 5000000) << i;
    ASSERT_EQ(r.x[i], e.x[i]);
    ASSERT_EQ(r.p[i], e.p[i]);
  }
  // Windows seek with ms_to_idx; compare with slicing the whole read.
  for (auto [a, b] : std::vector<std::pair<int64_t, int64_t>>{{5000000, 5001000}, {5123456, 5234567}, {0, 1}, {5399000, 9999999}}) {
    const EventStream w = read_event_file(p, a, b);
    const EventStream want = r.slice_time(a, b);
    EXPECT_EQ(w.t, want.t) << a << " " << b;
    EXPECT_EQ(w.y, want.y);
  }
  // Missing compression plugin: a clear error naming the filter and the package.
  H5Zunregister(32001);
  H5PLset_loading_state(0);
  try {
    read_event_file(p);
    FAIL() << "no error without the plugin";
  } catch (const Error& err) {
    EXPECT_NE(std::string(err.what()).find("hdf5-filter-plugin-blosc-serial"), std::string::npos) << err.what();
  }
  H5PLset_loading_state(H5PL_ALL_PLUGIN);
  std::filesystem::remove(p);
}

TEST(Hdf5, OurWriterTumVieLayoutRoundTripsCompressedAndNot) {
  const EventStream e = synthetic(30000, 1280, 720, 2);
  for (int mode = 0; mode < 3; ++mode) {
    if (mode == 2 && H5Zfilter_avail(32001) <= 0) continue;
    Hdf5WriteOptions o;
    o.gzip_level = mode == 1 ? 4 : 0;
    o.blosc = mode == 2;
    o.chunk = 4096;
    const std::string p = tmp("tumvie" + std::to_string(mode) + ".h5");
    write_hdf5_events(p, e, o);
    EventFileInfo info;
    const EventStream r = read_event_file(p, INT64_MIN, INT64_MAX, &info);
    EXPECT_EQ(info.format, "tumvie-h5");
    EXPECT_EQ(info.geometry_source, "header");
    EXPECT_EQ(r.width, 1280);
    EXPECT_EQ(r.t, e.t) << mode;
    EXPECT_EQ(r.x, e.x);
    EXPECT_EQ(r.y, e.y);
    EXPECT_EQ(r.p, e.p);
    const EventStream w = read_event_file(p, 200000, 300000);
    EXPECT_EQ(w.t, e.slice_time(200000, 300000).t);
    // Streaming chunks equal the whole read.
    auto rd = open_event_file(p);
    EventStream chunks;
    while (rd->read(chunks, 777)) {
    }
    EXPECT_EQ(chunks.t, e.t);
    std::filesystem::remove(p);
  }
}

TEST(Hdf5, MvsecLayout) {
  const std::string p = tmp("mvsec.hdf5");
  hid_t f = H5Fcreate(p.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  for (const char* g : {"/davis", "/davis/left"}) H5Gclose(H5Gcreate2(f, g, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
  std::vector<double> rows = {10, 20, 1504645177.42, 1, 345, 259, 1504645177.43, -1, 0, 0, 1504645177.5, 1};
  dataset(f, "/davis/left/events", H5T_NATIVE_DOUBLE, rows, false, {3, 4});
  H5Fclose(f);
  EventFileInfo info;
  const EventStream r = read_event_file(p, INT64_MIN, INT64_MAX, &info);
  EXPECT_EQ(info.format, "mvsec-h5");
  ASSERT_EQ(r.size(), 3u);
  EXPECT_EQ(r.width, 346);
  EXPECT_EQ(r.t[0], 1504645177420000);
  EXPECT_EQ(r.x[1], 345);
  EXPECT_EQ(r.p[1], -1);
  const EventStream w = read_event_file(p, 1504645177425000, 1504645177600000);  // binary search on t
  ASSERT_EQ(w.size(), 2u);
  EXPECT_EQ(w.x[0], 345);
  std::filesystem::remove(p);
}

// Many seeks in one pass: for every time (in any order, before the first event, on event times,
// between them, after the last) the index std::lower_bound gives on the timestamps, and the window
// it bounds equal to read_hdf5_window's, on a compressed MVSEC-layout file of 3 blocks (repeated
// timestamps straddling the block edges) and on our TUM-VIE layout (ms_to_idx); backwards time throws.
TEST(Hdf5, FirstEventsAtOrAfterEqualLowerBoundAndTheWindowSeek) {
  EventStream ev = synthetic(150000, 346, 260, 5);
  for (size_t i = 0; i < ev.size(); ++i) ev.t[i] = 1000 + static_cast<int64_t>(i / 3) * 7;  // runs of 3 equal times
  const std::string mv = tmp("seek_all_data.hdf5"), gt = tmp("seek_all_gt.hdf5"), tv = tmp("seek_all.h5");
  MvsecFrames fr;
  fr.width = 346;
  fr.height = 260;
  write_mvsec_hdf5(mv, gt, ev, fr, 1);
  Hdf5WriteOptions wo;
  wo.gzip_level = 1;
  write_hdf5_events(tv, ev, wo);
  Rng rng(3);
  std::vector<int64_t> q = {INT64_MIN / 2, 0, 999, 1000, 1001, ev.t[65535], ev.t[65536], ev.t[131071] + 1,
                            ev.t.back(), ev.t.back() + 1, INT64_MAX / 2};
  for (int k = 0; k < 40; ++k) q.push_back(500 + static_cast<int64_t>(rng.below(static_cast<uint64_t>(ev.t.back()))));
  for (const std::string& f : {mv, tv}) {
    const std::vector<int64_t> got = hdf5_first_events_at_or_after(f, q);
    ASSERT_EQ(got.size(), q.size());
    for (size_t k = 0; k < q.size(); ++k) {
      const int64_t want = std::lower_bound(ev.t.begin(), ev.t.end(), q[k]) - ev.t.begin();
      EXPECT_EQ(got[k], want) << f << " t " << q[k];
    }
    for (size_t k = 0; k + 1 < q.size(); k += 2) {
      const int64_t t0 = std::min(q[k], q[k + 1]), t1 = std::max(q[k], q[k + 1]);
      const std::vector<int64_t> b = hdf5_first_events_at_or_after(f, {t0, t1});
      const EventStream a = read_hdf5_rows(f, b[0], b[1]), w = read_hdf5_window(f, t0, t1);
      ASSERT_EQ(a.size(), w.size()) << f << " [" << t0 << ", " << t1 << ")";
      EXPECT_TRUE(a.t == w.t && a.x == w.x && a.y == w.y && a.p == w.p) << f;
    }
    EXPECT_THROW(read_hdf5_rows(f, 5, 4), Error);
    EXPECT_THROW(read_hdf5_rows(f, 0, static_cast<int64_t>(ev.size()) + 1), Error);
  }
  // Time going backwards in an MVSEC file (our writer refuses such streams: raw rows here): the
  // pass names the event.
  std::swap(ev.t[70000], ev.t[70010]);
  std::vector<double> rows;
  for (size_t i = 0; i < ev.size(); ++i) rows.insert(rows.end(), {double(ev.x[i]), double(ev.y[i]), ev.t[i] * 1e-6, double(ev.p[i])});
  hid_t f = H5Fcreate(mv.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  for (const char* g : {"/davis", "/davis/left"}) H5Gclose(H5Gcreate2(f, g, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
  dataset(f, "/davis/left/events", H5T_NATIVE_DOUBLE, rows, false, {ev.size(), 4});
  H5Fclose(f);
  try {
    hdf5_first_events_at_or_after(mv, {ev.t.back()});
    ADD_FAILURE() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("time goes backwards at event 70001"), std::string::npos) << e.what();
  }
  for (const std::string& f : {mv, gt, tv}) std::filesystem::remove(f);
}

TEST(Hdf5, MissingDatasetsAndBadValuesGiveClearErrors) {
  const std::string p = tmp("bad.h5");
  hid_t f = H5Fcreate(p.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  H5Gclose(H5Gcreate2(f, "/events", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT));
  dataset(f, "/events/x", H5T_NATIVE_UINT16, std::vector<uint16_t>{1, 2}, false);
  dataset(f, "/events/y", H5T_NATIVE_UINT16, std::vector<uint16_t>{1, 2}, false);
  dataset(f, "/events/t", H5T_NATIVE_INT64, std::vector<int64_t>{5, 4}, false);
  H5Fclose(f);
  try {
    read_event_file(p);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("'/events/p'"), std::string::npos) << e.what();
  }
  f = H5Fopen(p.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
  dataset(f, "/events/p", H5T_NATIVE_UINT8, std::vector<uint8_t>{1, 0}, false);
  H5Fclose(f);
  try {
    read_event_file(p);
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("time goes backwards"), std::string::npos) << e.what();
  }
  f = H5Fcreate(p.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  H5Fclose(f);
  EXPECT_THROW(read_event_file(p), Error);  // no event datasets
  std::filesystem::remove(p);
}

}  // namespace
}  // namespace evn::events

namespace evn::events {
namespace {

// EI-Nexus' rectified MVSEC layout: sub-pixel events survive the round trip exactly, windows return
// exactly the events a filter would, and bad rows are named.
TEST(Hdf5, MvsecRectifiedFloatEventsAndWindows) {
  const std::string p = tmp("seq_rectified.h5");
  WarpedEvents ev;
  ev.width = 346;
  ev.height = 260;
  Rng rng(9);
  int64_t t = 5'000'000;
  for (int i = 0; i < 3000; ++i) {
    t += static_cast<int64_t>(rng.uniform() * 40);
    ev.x.push_back(static_cast<float>(rng.uniform() * 345));
    ev.y.push_back(static_cast<float>(rng.uniform() * 259));
    ev.t.push_back(t);
    ev.p.push_back(rng.uniform() < 0.5 ? 1 : -1);
  }
  const std::vector<uint8_t> images(2 * 346 * 260, 7);
  write_mvsec_rectified(p, ev, images, 2);
  for (auto [t0, t1] : {std::pair<int64_t, int64_t>{0, INT64_MAX}, {ev.t[100], ev.t[2000]}, {ev.t[100] + 1, ev.t[100] + 2},
                        {t + 1, t + 100}}) {
    const WarpedEvents w = read_mvsec_float_window(p, "davis/left/events_rect", t0, t1, 346, 260);
    std::vector<size_t> want;
    for (size_t i = 0; i < ev.size(); ++i)
      if (ev.t[i] >= t0 && ev.t[i] < t1) want.push_back(i);
    ASSERT_EQ(w.size(), want.size()) << t0;
    for (size_t k = 0; k < want.size(); ++k) {
      ASSERT_EQ(w.x[k], ev.x[want[k]]);
      ASSERT_EQ(w.y[k], ev.y[want[k]]);
      ASSERT_EQ(w.t[k], ev.t[want[k]]);
      ASSERT_EQ(w.p[k], ev.p[want[k]]);
    }
  }
  try {
    read_mvsec_float_window(p, "davis/left/events_rect", 0, INT64_MAX, 100, 100);  // the wrong sensor
    FAIL();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("not an event on the 100x100 sensor"), std::string::npos) << e.what();
  }
  EXPECT_THROW(read_mvsec_float_window(p, "davis/left/events", 0, 1, 346, 260), Error);
  std::filesystem::remove(p);
}

}  // namespace
}  // namespace evn::events

namespace evn::events {
namespace {

// Debian's libhdf5 is built thread-safe (it serialises its own calls), so our readers and writers
// may run on several threads at once: windows read concurrently equal the serial reads.
TEST(Hdf5, ReadersAndWritersAreSafeFromManyThreads) {
  hbool_t threadsafe = 0;
  H5is_library_threadsafe(&threadsafe);
  ASSERT_TRUE(threadsafe) << "this libhdf5 is built without thread safety; EvNexus' HDF5 readers assume it";
  const EventStream ev = uniform_random_events(200000, 320, 240, 4, 20);
  const std::string p = tmp("threads.h5");
  write_hdf5_events(p, ev);
  const int64_t span = ev.t.back() - ev.t.front();
  std::vector<std::pair<int64_t, int64_t>> windows;
  for (int k = 0; k < 24; ++k) windows.push_back({ev.t.front() + span * k / 30, ev.t.front() + span * (k + 5) / 30});
  std::vector<size_t> want;
  for (auto [a, b] : windows) want.push_back(read_event_file(p, a, b).size());
  std::atomic<int> bad{0};
  std::vector<std::thread> th;
  for (int w = 0; w < 4; ++w)
    th.emplace_back([&, w] {
      for (int rep = 0; rep < 3; ++rep)
        for (size_t k = 0; k < windows.size(); ++k) {
          const EventStream e = read_event_file(p, windows[k].first, windows[k].second);
          if (e.size() != want[k] || (!e.empty() && e.t.front() < windows[k].first)) ++bad;
        }
      write_hdf5_events(tmp("threads_w" + std::to_string(w) + ".h5"), ev.slice_index(0, 1000));
    });
  for (auto& t : th) t.join();
  EXPECT_EQ(bad.load(), 0);
  for (int w = 0; w < 4; ++w) {
    const std::string q = tmp("threads_w" + std::to_string(w) + ".h5");
    EXPECT_EQ(read_event_file(q).size(), 1000u);
    std::filesystem::remove(q);
  }
  std::filesystem::remove(p);
}

}  // namespace
}  // namespace evn::events
