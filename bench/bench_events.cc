// Event benchmarks: decode throughput per format (M events/s) and the voxel grid at 1M / 10M events
// on 346x260 and 1280x720 (events/s, GB/s of input + output). Run: build/bench/bench_events
#include <benchmark/benchmark.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "core/parallel.h"
#include "core/rng.h"
#include "events/hdf5_events.h"
#include "events/readers.h"
#include "events/voxel_grid.h"

namespace {
using namespace evn;
using namespace evn::events;

EventStream synthetic(size_t n, int w, int h, uint64_t seed) { return uniform_random_events(n, w, h, seed); }

std::string shared_file(const std::string& name) {
  const char* d = std::getenv("EVN_SHARED_DIR");
  const std::string p = std::string(d ? d : "../shared") + "/data/events/" + name;
  return std::filesystem::exists(p) ? p : "";
}

// Streaming decode into a reused chunk (the multi-GB path): measures the decoder, not the page
// faults of a fresh whole-file array (which dominate read_event_file on this VM).
void decode(benchmark::State& st, const std::string& path) {
  if (path.empty()) {
    st.SkipWithError("file not found (set EVN_SHARED_DIR)");
    return;
  }
  size_t n = 0;
  EventStream chunk;
  chunk.reserve(1 << 20);
  for (auto _ : st) {
    auto r = open_event_file(path);
    n = 0;
    bool more = true;
    while (more) {
      chunk.x.clear();
      chunk.y.clear();
      chunk.t.clear();
      chunk.p.clear();
      more = r->read(chunk, 1 << 20);
      n += chunk.size();
    }
  }
  st.counters["Mev_per_s"] = benchmark::Counter(static_cast<double>(n) * st.iterations() * 1e-6, benchmark::Counter::kIsRate);
  st.counters["events"] = static_cast<double>(n);
}

void BM_DecodeEvt2Real(benchmark::State& st) { decode(st, shared_file("evt2_sample.raw")); }
void BM_DecodeEvt3Real(benchmark::State& st) { decode(st, shared_file("evt3_sample.raw")); }
void BM_DecodeDatReal(benchmark::State& st) { decode(st, shared_file("ncars_sample.dat")); }
void BM_DecodeEvt2Synthetic10M(benchmark::State& st) {
  static const std::string p = [] {
    const std::string f = (std::filesystem::temp_directory_path() / "evn_bench_10M.raw").string();
    write_evt2(f, synthetic(10'000'000, 1280, 720, 1));
    return f;
  }();
  decode(st, p);
}
void BM_DecodeNpySynthetic10M(benchmark::State& st) {
  static const std::string p = [] {
    const std::string f = (std::filesystem::temp_directory_path() / "evn_bench_10M.npy").string();
    write_npy_events(f, synthetic(10'000'000, 1280, 720, 1));
    return f;
  }();
  decode(st, p);
}
// 10 M events over ~100 s (346x260), written once per format for the synthetic and window benchmarks.
std::string long_recording(bool evt3) {
  static const EventStream e = uniform_random_events(10'000'000, 346, 260, 3, 20);
  const std::string f = (std::filesystem::temp_directory_path() / (evt3 ? "evn_bench_long3.raw" : "evn_bench_long2.raw")).string();
  if (!std::filesystem::exists(f)) evt3 ? write_evt3(f, e) : write_evt2(f, e);
  return f;
}
void BM_DecodeEvt3Synthetic10M(benchmark::State& st) { decode(st, long_recording(true)); }
// A 50 ms window near the end of the 100 s recording: seeking (EVT2 binary search, EVT3 TIME_HIGH
// index built on open) against decoding from the start.
void BM_RawWindowRead(benchmark::State& st) {
  const bool evt3 = st.range(0) == 3;
  const std::string p = long_recording(evt3);
  const int64_t t0 = 90'000'000, t1 = t0 + 50'000;
  size_t n = 0;
  for (auto _ : st) n = read_event_file(p, t0, t1).size();
  st.counters["events"] = static_cast<double>(n);
}
// 100 ms windows of a compressed MVSEC-layout file (no ms_to_idx; 4.5 M events over 10 s, as a
// simulated corpus sequence, gzip 1): mode 0 seeks each window by binary search (every probe decodes
// a 512 KB chunk), mode 1 reads rows found beforehand by hdf5_first_events_at_or_after (the aligned
// pairs' index: one pass for all windows, timed apart as mode 2).
void BM_MvsecWindowRead(benchmark::State& st) {
  static const std::string p = [] {
    EventStream e = uniform_random_events(4'500'000, 346, 260, 4, 4);
    const std::string f = (std::filesystem::temp_directory_path() / "evn_bench_mvsec_data.hdf5").string();
    MvsecFrames fr;
    fr.width = 346;
    fr.height = 260;
    write_mvsec_hdf5(f, f + ".gt", e, fr, 1);
    return f;
  }();
  std::vector<int64_t> q;
  for (int k = 1; k <= 40; ++k) q.insert(q.end(), {k * 200'000 - 100'000, k * 200'000});
  const std::vector<int64_t> rows = hdf5_first_events_at_or_after(p, q);
  size_t n = 0;
  for (auto _ : st) {
    n = 0;
    if (st.range(0) == 2) {
      benchmark::DoNotOptimize(hdf5_first_events_at_or_after(p, q));
      continue;
    }
    for (size_t k = 0; k < q.size(); k += 2)
      n += st.range(0) == 0 ? read_hdf5_window(p, q[k], q[k + 1]).size() : read_hdf5_rows(p, rows[k], rows[k + 1]).size();
  }
  st.counters["windows"] = st.range(0) == 2 ? 0 : static_cast<double>(q.size() / 2);
  st.counters["events"] = static_cast<double>(n);
}
BENCHMARK(BM_DecodeEvt3Synthetic10M)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_MvsecWindowRead)->ArgName("mode")->Arg(0)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_RawWindowRead)->ArgName("evt")->Arg(2)->Arg(3)->Unit(benchmark::kMillisecond)->UseRealTime();

// The real EVT3 payload repeated 20 times (TIME_HIGH restarts read as 24-bit wraps): 4.4 M events.
void BM_DecodeEvt3Real20x(benchmark::State& st) {
  static const std::string p = [] {
    const std::string src = shared_file("evt3_sample.raw");
    if (src.empty()) return std::string();
    std::ifstream f(src, std::ios::binary);
    std::string all((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    size_t hdr = 0;
    while (hdr < all.size() && all[hdr] == '%') hdr = all.find('\n', hdr) + 1;
    std::string out = all.substr(0, hdr);
    for (int k = 0; k < 20; ++k) out += all.substr(hdr);
    const std::string dst = (std::filesystem::temp_directory_path() / "evn_bench_evt3_20x.raw").string();
    std::ofstream(dst, std::ios::binary) << out;
    return dst;
  }();
  decode(st, p);
}
BENCHMARK(BM_DecodeEvt3Real20x)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_DecodeEvt2Real)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_DecodeEvt3Real)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_DecodeDatReal)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_DecodeEvt2Synthetic10M)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_DecodeNpySynthetic10M)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_VoxelGrid(benchmark::State& st) {
  const size_t n = static_cast<size_t>(st.range(0));
  const int w = static_cast<int>(st.range(1)), h = static_cast<int>(st.range(2));
  const EventStream e = synthetic(n, w, h, 2);
  VoxelGridOptions o;
  for (auto _ : st) benchmark::DoNotOptimize(voxel_grid(e, o).data());
  const double bytes = static_cast<double>(n) * 13 + 17.0 * w * h * 4;
  st.counters["Mev_per_s"] = benchmark::Counter(static_cast<double>(n) * st.iterations() * 1e-6, benchmark::Counter::kIsRate);
  st.counters["GB_per_s"] = benchmark::Counter(bytes * st.iterations() * 1e-9, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_VoxelGrid)->ArgNames({"events", "W", "H"})
    ->ArgsProduct({{1'000'000, 10'000'000}, {346}, {260}})
    ->ArgsProduct({{1'000'000, 10'000'000}, {1280}, {720}})
    ->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

int main(int argc, char** argv) {
  set_num_threads(0);
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
