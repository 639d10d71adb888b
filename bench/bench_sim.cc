// Simulator benchmarks: rendering (rays/s) for each rig camera, one ESIM step (render + crossings)
// and whole-sequence throughput. Needs the photo registry's packages. Run: build/bench/bench_sim
// Dataset-level figures (events/s, frames/s for a 10 s sequence): evnexus simulate ... --json.
#include <benchmark/benchmark.h>

#include <filesystem>

#include "events/esim.h"
#include "geometry/scene.h"
#include "train/simulate.h"

namespace {
using namespace evn;

const geometry::Scene* scene() {
  static const geometry::Scene* s = [] () -> const geometry::Scene* {
    const auto photos = train::available_photos({train::PhotoSplit::kTraining, {}});
    if (photos.empty()) return nullptr;
    Rng rng(1);
    return new geometry::Scene(geometry::Scene::room(train::load_textures(photos), geometry::RoomOptions(), rng));
  }();
  return s;
}

geometry::Camera rig_camera(int which) {
  const train::Rig davis = train::Rig::davis(), tum = train::Rig::tumvie();
  return which == 0 ? davis.frame.camera : which == 1 ? tum.event[0].camera : tum.frame.camera;
}

// Arg 0: DAVIS 346x260, 1: TUM-VIE event 640x360, 2: TUM-VIE frame 512x512; arg 1: supersample.
void BM_Render(benchmark::State& st) {
  if (!scene()) return st.SkipWithError("photos missing (scripts/setup.sh installs them)");
  const geometry::Camera cam = rig_camera(static_cast<int>(st.range(0)));
  const int ss = static_cast<int>(st.range(1));
  const geometry::Renderer r(cam, {ss});
  std::vector<float> img(static_cast<size_t>(cam.width) * cam.height);
  geometry::Pose T;
  double t = 0;
  for (auto _ : st) {
    T.p.x() = 0.1 * std::sin(t += 0.01);
    r.render(*scene(), T, img.data());
    benchmark::DoNotOptimize(img.data());
  }
  const double rays = static_cast<double>(cam.width) * cam.height * ss * ss;
  st.counters["Mrays_per_s"] = benchmark::Counter(rays * st.iterations() * 1e-6, benchmark::Counter::kIsRate);
  st.counters["frames_per_s"] = benchmark::Counter(static_cast<double>(st.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_Render)->ArgNames({"cam", "ss"})->Args({0, 1})->Args({0, 2})->Args({1, 1})->Args({2, 2})
    ->Unit(benchmark::kMillisecond)->UseRealTime();

// 50 ms of ESIM on the TUM-VIE event camera along a handheld trajectory: events/s of wall time.
void BM_EsimTumVieEventCamera(benchmark::State& st) {
  if (!scene()) return st.SkipWithError("photos missing (scripts/setup.sh installs them)");
  const geometry::Camera cam = rig_camera(1);
  const geometry::Renderer r(cam, {1});
  geometry::TrajectoryOptions to;
  to.seconds = 1;
  Rng rng(2);
  const geometry::Trajectory traj = geometry::Trajectory::random(to, rng);
  int64_t events = 0, renders = 0;
  for (auto _ : st) {
    events::EventSimulator sim(cam.width, cam.height, events::EsimOptions());
    events::EventStream ev;
    sim.run([&](int64_t t, float* img) { r.render(*scene(), traj.at(static_cast<double>(t) * 1e-6), img); }, 200'000,
            250'000, &ev);
    events += static_cast<int64_t>(ev.size());
    renders += sim.stats().renders;
  }
  st.counters["Mev_per_s"] = benchmark::Counter(static_cast<double>(events) * 1e-6, benchmark::Counter::kIsRate);
  st.counters["renders_per_s"] = benchmark::Counter(static_cast<double>(renders), benchmark::Counter::kIsRate);
  st.counters["sim_ms_per_s"] = benchmark::Counter(50.0 * st.iterations(), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_EsimTumVieEventCamera)->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(2);

}  // namespace

BENCHMARK_MAIN();
