// Geometry benchmarks: MNN matching, F-RANSAC and relative pose, each beside OpenCV's function in
// the same run, with accuracy counters next to time. Run: build/bench/bench_geometry
#include <benchmark/benchmark.h>

#include <Eigen/Dense>
#include <algorithm>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>

#include "core/parallel.h"
#include "geometry/matching.h"
#include "geometry/metrics.h"
#include "geometry/pose.h"
#include "geometry/synthetic_scene.h"

namespace {
using namespace evn;
using namespace evn::geometry;

Tensor unit_rows(int64_t n, int64_t d, uint64_t seed) {
  Rng rng(seed);
  Tensor t({n, d});
  for (int64_t i = 0; i < n; ++i) {
    double s = 0;
    for (int64_t k = 0; k < d; ++k) s += std::pow(t[i * d + k] = static_cast<float>(rng.normal()), 2);
    for (int64_t k = 0; k < d; ++k) t[i * d + k] /= static_cast<float>(std::sqrt(s));
  }
  return t;
}

// precision 0 = float32, 1 = bf16 inputs with float accumulation
void BM_MatchMnn(benchmark::State& st) {
  const int64_t n = st.range(0);
  Tensor a = unit_rows(n, 256, 1), b = unit_rows(n, 256, 2);
  MatchOptions o;
  o.bf16 = st.range(1) == 1;
  size_t m = 0;
  for (auto _ : st) m = match_mnn(a, b, o).size();
  st.SetLabel(o.bf16 ? "bf16" : "fp32");
  st.counters["matches"] = static_cast<double>(m);
  st.counters["GFLOPs"] = benchmark::Counter(2.0 * n * n * 256 * 1e-9 * st.iterations(), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_MatchMnn)->ArgNames({"keypoints", "bf16"})->ArgsProduct({{1024, 4096}, {0, 1}})->Unit(benchmark::kMillisecond)->UseRealTime();

std::vector<TwoViewScene> scenes(int n_matches, double outlier_fraction = 0.5) {
  Rng rng(7);
  std::vector<TwoViewScene> v;
  for (int i = 0; i < 8; ++i)
    v.push_back(make_scene(rng, static_cast<size_t>(n_matches), 0.5, outlier_fraction, pinhole(640, 480, 500), pinhole(640, 480, 500)));
  return v;
}

std::vector<cv::Point2d> cv_points(const Points2& p) {
  std::vector<cv::Point2d> r;
  for (const auto& x : p) r.emplace_back(x.x(), x.y());
  return r;
}

// Accuracy: median Sampson distance of the true inliers under the estimated F, and the recall of
// true inliers in the returned mask.
void fundamental_accuracy(benchmark::State& st, const TwoViewScene& s, const Eigen::Matrix3d& F,
                          const std::vector<uint8_t>& mask, double* err, double* recall) {
  std::vector<double> e;
  size_t hit = 0;
  for (size_t i = 0; i < s.num_inliers; ++i) {
    e.push_back(sampson_distance(F, s.x0[i], s.x1[i]));
    hit += mask.size() > i && mask[i];
  }
  std::nth_element(e.begin(), e.begin() + e.size() / 2, e.end());
  *err += e[e.size() / 2];
  *recall += static_cast<double>(hit) / static_cast<double>(s.num_inliers);
}

// impl 0 = ours (7-point), 1 = OpenCV findFundamentalMat(FM_RANSAC, 1.0 px, 0.999). inlier_pct 10
// is the self-distillation step's case (about 20 of 200 teacher matches fit one F): every
// estimator runs its iteration cap (ours 10,000, OpenCV's 1,000), so it times one iteration.
void BM_FundamentalRansac(benchmark::State& st) {
  const auto sc = scenes(static_cast<int>(st.range(0)), 1.0 - static_cast<double>(st.range(2)) / 100.0);
  const bool ours = st.range(1) == 0;
  double err = 0, recall = 0;
  size_t k = 0;
  for (auto _ : st) {
    const TwoViewScene& s = sc[k++ % sc.size()];
    Eigen::Matrix3d F;
    std::vector<uint8_t> mask;
    if (ours) {
      FundamentalOptions o;
      const FundamentalResult r = estimate_fundamental(s.x0, s.x1, o);
      F = r.F;
      mask = r.stats.inlier_mask;
    } else {
      cv::Mat m;
      cv::Mat Fc = cv::findFundamentalMat(cv_points(s.x0), cv_points(s.x1), cv::FM_RANSAC, 1.0, 0.999, m);
      cv::cv2eigen(Fc.rowRange(0, 3), F);
      mask.assign(m.begin<uint8_t>(), m.end<uint8_t>());
    }
    fundamental_accuracy(st, s, F, mask, &err, &recall);
  }
  st.counters["median_sampson_px"] = err / static_cast<double>(k);
  st.counters["inlier_recall"] = recall / static_cast<double>(k);
  st.SetLabel(ours ? "evnexus" : "opencv");
}
BENCHMARK(BM_FundamentalRansac)->ArgNames({"matches", "impl", "inlier_pct"})
    ->ArgsProduct({{300, 2000}, {0, 1}, {50}})
    ->Args({200, 0, 10})
    ->Args({200, 1, 10})
    ->Unit(benchmark::kMillisecond);

// impl 0 = ours (B 4.1 protocol), 1 = ours + Ceres refinement, 2 = OpenCV on pixels with K
// (findEssentialMat(pts, K, RANSAC, 0.999, 1.0) + recoverPose).
void BM_RelativePose(benchmark::State& st) {
  const auto sc = scenes(static_cast<int>(st.range(0)));
  const int impl = static_cast<int>(st.range(1));
  std::vector<double> errs;
  size_t k = 0;
  for (auto _ : st) {
    const TwoViewScene& s = sc[k++ % sc.size()];
    Eigen::Matrix3d R;
    Eigen::Vector3d t;
    bool ok = true;
    if (impl < 2) {
      RelativePoseOptions o;
      o.refine = impl == 1;
      const RelativePose p = estimate_relative_pose(s.x0, s.x1, s.cam0, s.cam1, o);
      ok = p.success;
      R = p.R;
      t = p.t;
    } else {
      cv::Mat K;
      cv::eigen2cv(s.cam0.K(), K);
      cv::Mat mask, Rc, tc;
      const auto a = cv_points(s.x0), b = cv_points(s.x1);
      cv::Mat E = cv::findEssentialMat(a, b, K, cv::RANSAC, 0.999, 1.0, mask);
      ok = !E.empty() && cv::recoverPose(E.rowRange(0, 3), a, b, K, Rc, tc, mask) > 0;
      if (ok) {
        cv::cv2eigen(Rc, R);
        t = Eigen::Vector3d(tc.at<double>(0), tc.at<double>(1), tc.at<double>(2));
      }
    }
    errs.push_back(ok ? pose_error_deg(R, t, s.R, s.t) : INFINITY);
  }
  std::sort(errs.begin(), errs.end());
  st.counters["median_pose_err_deg"] = errs[errs.size() / 2];
  st.SetLabel(impl == 0 ? "evnexus" : impl == 1 ? "evnexus+ceres" : "opencv");
}
BENCHMARK(BM_RelativePose)->ArgNames({"matches", "impl"})->ArgsProduct({{300, 2000}, {0, 1, 2}})
    ->Unit(benchmark::kMillisecond);

}  // namespace

int main(int argc, char** argv) {
  set_num_threads(0);
  cv::setNumThreads(num_threads());
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
