#include "tools/eval_cli.h"

#include <cctype>
#include <cmath>
#include <cstdlib>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <algorithm>
#include <map>
#include <sstream>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <tbb/parallel_pipeline.h>
#include <tbb/task_arena.h>

#include "core/error.h"
#include "core/file_io.h"
#include "core/parallel.h"
#include "core/progress.h"
#include "core/pth.h"
#include "events/hdf5_events.h"
#include "events/pseudo_image.h"
#include "events/readers.h"
#include "events/voxel_grid.h"
#include "events/warp.h"
#include "geometry/image_mat.h"
#include "geometry/matching.h"
#include "geometry/metrics.h"
#include "geometry/pose.h"
#include "nn/inference.h"
#include "nn/keypoints.h"
#include "tools/eval_data.h"
#include "tools/model_cli.h"
#include "train/simulate.h"

namespace evn::tools {

namespace {

struct EvalArgs {
  std::string benchmark, image_weights, event_weights, baseline, out, data;
  int top_k = 1024, plots = 4, threads = 0, limit = 0, tasks_per_sequence = 100;
  int64_t window_us = 20'000, window_us_mvsec = 400'000;
  std::string sequences = "indoor_flying4,outdoor_day1", pairs_dir, write_tasks;
  int trim0 = 20, trim1 = 40;
  std::string rectify = "auto", calibration;
  int frame_step = 0;
  std::string precision = "fp32";
};


struct Result {
  int64_t id = 0;
  std::string sequence;
  int64_t kp0 = 0, kp1 = 0, matches = 0, inliers = 0;
  double err_R = NAN, err_t = NAN, err = NAN;
  bool success = false;
};

// One task's inputs, read by the pipeline's serial stage.
struct Pair {
  size_t k = 0;
  events::EventStream ev;     // [t0 - window, t0), on the event camera's geometry
  bool rectified = false;     // the task's event_rectify applied: use rect, not ev
  events::WarpedEvents rect;  // sub-pixel rectified events
  cv::Mat frame;              // grey (rectified when the task says so)
  cv::Mat oracle;             // --baseline oracle-frame: the event camera's rendered grey frame at t0
};

// What sees the event camera's view: the event branch, or SuperPoint on a stand-in image.
enum class EventView { kBranch, kPseudoImage, kOracleFrame };

// One pair's networks: the fast paths own their activation buffers, so each pair in flight has its own.
struct Networks {
  std::unique_ptr<nn::FastSuperPoint> sp;
  std::unique_ptr<nn::FastEventBranch> eb;  // null for the baselines
};

void load_pair(const std::string& root, const nlohmann::json& t, Rectifier& rectifier, EventView view, Pair& p) {
  if (view == EventView::kOracleFrame) {
    if (!t.contains("oracle_frame_file"))
      fail("eval", "task ", t.at("id").dump(), " has no oracle_frame_file: simulate the benchmark with --oracle-frames");
    p.oracle = load_frame(root, t.at("oracle_frame_file").get<std::string>(), 0);
  }
  const geometry::Camera ce = train::camera_from_json(t.at("event_camera"), "task " + t.at("id").dump());
  const auto [tb, te] = event_window(t);
  const std::string ef = t.at("event_file").get<std::string>();
  if (const size_t hash = ef.find('#'); hash != std::string::npos) {  // sub-pixel events (EI-Nexus' rectified MVSEC)
    p.rect = events::read_mvsec_float_window(root + "/" + ef.substr(0, hash), ef.substr(hash + 1), tb, te, ce.width,
                                             ce.height);
    p.rectified = true;
  } else {
    p.ev = events::read_event_file(root + "/" + ef, tb, te);
    p.ev.width = ce.width;
    p.ev.height = ce.height;
    p.rectified = rectifier.events(t, p.ev, &p.rect);
    if (p.rectified) p.ev = {};
  }
  const cv::Mat raw = load_frame(root, t.at("frame_file").get<std::string>(), t.at("frame_index").get<int64_t>());
  if (!rectifier.frame(t, raw, &p.frame)) p.frame = raw;
}

// Both views' features, MNN matches, the relative pose and its error; a match plot if asked.
Result evaluate_pair(const Pair& p, const nlohmann::json& t, Networks& nets, const nn::KeypointOptions& ko, EventView view,
                     const std::string& out, bool plot) {
  Result r;
  r.id = t.at("id").get<int64_t>();
  r.sequence = t.at("sequence").get<std::string>();
  const geometry::Camera ce = train::camera_from_json(t.at("event_camera"), "task " + std::to_string(r.id));
  const geometry::Camera cf = train::camera_from_json(t.at("frame_camera"), "task " + std::to_string(r.id));
  const events::EventStream ev = p.rectified ? events::to_pixels(p.rect) : events::EventStream();
  const events::EventStream& pixels = p.rectified ? ev : p.ev;  // for the pseudo-image and the plot
  nn::Features fe;
  if (view == EventView::kOracleFrame) {  // SuperPoint on what a frame camera there would have seen
    fe = nn::extract_superpoint(*nets.sp, gray_tensor(p.oracle), ko);
  } else if (view == EventView::kPseudoImage) {  // SuperPoint on the latest-polarity image, grey = 0.299 R + 0.587 G + 0.114 B (kornia)
    const std::vector<uint8_t> bgr = events::latest_polarity_bgr(pixels);
    Tensor g({ce.height, ce.width});
    for (int64_t i = 0; i < g.numel(); ++i)
      g[i] = (0.114f * bgr[3 * i] + 0.587f * bgr[3 * i + 1] + 0.299f * bgr[3 * i + 2]) / 255.f;
    fe = nn::extract_superpoint(*nets.sp, g, ko);
  } else {
    events::VoxelGridOptions vo;
    vo.bins = static_cast<int>(nets.eb->in_channels()) - 1;
    fe = nn::extract_events(*nets.eb, p.rectified ? events::voxel_grid(p.rect, vo) : events::voxel_grid(p.ev, vo), ko);
  }
  const nn::Features ff = nn::extract_superpoint(*nets.sp, gray_tensor(p.frame), ko);
  Eigen::Matrix3d Rg;
  Eigen::Vector3d tg;
  train::task_ground_truth(t, &Rg, &tg);
  const train::PoseOutcome o = train::pose_outcome(fe, ff, ce, cf, Rg, tg);
  r.kp0 = o.kp0, r.kp1 = o.kp1, r.matches = o.matches, r.inliers = o.inliers;
  r.err_R = o.err_R, r.err_t = o.err_t, r.err = o.err, r.success = o.success;
  const geometry::Matches& m = o.m;
  const geometry::Points2 &p0 = o.p0, &p1 = o.p1;
  const geometry::RelativePose& pose = o.pose;
  if (!plot || out.empty()) return r;
  const std::vector<uint8_t> bgr = events::latest_polarity_bgr(pixels);
  const cv::Mat left(pixels.height, pixels.width, CV_8UC3, const_cast<uint8_t*>(bgr.data()));
  cv::Mat right;
  cv::cvtColor(p.frame, right, cv::COLOR_GRAY2BGR);
  cv::Mat canvas(std::max(left.rows, right.rows), left.cols + right.cols, CV_8UC3, cv::Scalar(0, 0, 0));
  left.copyTo(canvas(cv::Rect(0, 0, left.cols, left.rows)));
  right.copyTo(canvas(cv::Rect(left.cols, 0, right.cols, right.rows)));
  for (size_t q = 0; q < m.size(); ++q) {
    const bool inl = pose.success && q < pose.inlier_mask.size() && pose.inlier_mask[q];
    const cv::Scalar col = inl ? cv::Scalar(0, 220, 0) : cv::Scalar(0, 0, 220);
    const cv::Point A(static_cast<int>(p0[q].x()), static_cast<int>(p0[q].y()));
    const cv::Point Bp(static_cast<int>(p1[q].x()) + left.cols, static_cast<int>(p1[q].y()));
    cv::line(canvas, A, Bp, col, 1, cv::LINE_AA);
  }
  char txt[160];
  std::snprintf(txt, sizeof txt, "task %lld  matches %lld  inliers %lld  error %.2f deg", static_cast<long long>(r.id),
                static_cast<long long>(r.matches), static_cast<long long>(r.inliers), r.err);
  cv::putText(canvas, txt, cv::Point(8, 18), cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
  char fn[64];
  std::snprintf(fn, sizeof fn, "/plots/task%05lld.png", static_cast<long long>(r.id));
  geometry::write_png(out + fn, canvas);
  return r;
}

// The recall curves of pose errors up to 30 degrees as a PNG, one polyline per (name, errors in
// degrees; non-finite: a failed pose), in order; "pooled" (or every line, with bold) drawn thick.
void plot_curves(const std::string& path, const std::vector<std::pair<std::string, std::vector<double>>>& groups,
                 bool bold = false) {
  int legend = 0;  // the legend column grows to the longest name
  for (const auto& g : groups)
    legend = std::max(legend, cv::getTextSize(g.first, cv::FONT_HERSHEY_SIMPLEX, 0.45, 1, nullptr).width);
  const int R = std::max(160, legend + 20), W = 480 + R, H = 420, L = 60, B = 50, T = 20;
  cv::Mat c(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  auto px = [&](double e, double r) {
    return cv::Point(L + static_cast<int>(e / 30.0 * (W - L - R)), H - B - static_cast<int>(r * (H - B - T)));
  };
  cv::rectangle(c, px(0, 0), px(30, 1), cv::Scalar(0, 0, 0), 1);
  for (int e = 0; e <= 30; e += 5) {
    cv::line(c, px(e, 0), px(e, 1), cv::Scalar(225, 225, 225), 1);
    cv::putText(c, std::to_string(e), px(e, 0) + cv::Point(-8, 18), cv::FONT_HERSHEY_SIMPLEX, 0.4, cv::Scalar(0, 0, 0));
  }
  for (int r = 0; r <= 10; r += 2)
    cv::putText(c, std::to_string(r * 10) + "%", px(0, r / 10.0) + cv::Point(-45, 4), cv::FONT_HERSHEY_SIMPLEX, 0.4,
                cv::Scalar(0, 0, 0));
  cv::putText(c, "pose error (deg)", cv::Point(W / 2 - 80, H - 12), cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(0, 0, 0));
  const cv::Scalar colours[] = {{200, 80, 0}, {0, 140, 0}, {0, 0, 200}, {160, 0, 160}, {0, 140, 160}, {90, 90, 90}};
  int k = 0;
  for (const auto& [name, errs] : groups) {
    const cv::Scalar col = colours[k % 6];
    std::vector<double> e;
    for (double v : errs) e.push_back(std::isfinite(v) ? v : 1e9);
    std::sort(e.begin(), e.end());
    std::vector<cv::Point> pts = {px(0, 0)};
    for (size_t i = 0; i < e.size() && e[i] <= 30; ++i) {
      pts.push_back(px(e[i], static_cast<double>(i) / e.size()));
      pts.push_back(px(e[i], static_cast<double>(i + 1) / e.size()));
    }
    const double last = pts.empty() ? 0 : (H - B - pts.back().y) / static_cast<double>(H - B - T);
    pts.push_back(px(30, last));
    cv::polylines(c, pts, false, col, bold || name == "pooled" ? 2 : 1, cv::LINE_AA);
    cv::putText(c, name, cv::Point(W - R + 10, T + 18 * (k + 1)), cv::FONT_HERSHEY_SIMPLEX, 0.45, col);
    ++k;
  }
  geometry::write_png(path, c);
}

int run_eval(const EvalArgs& a) {
  set_num_threads(a.threads);
  const bool tumvie = a.benchmark == "tumvie", mvsec = a.benchmark == "mvsec-rpe";
  if ((tumvie || mvsec) && a.data.empty()) fail("eval", "--benchmark ", a.benchmark, " needs --data DIR (the dataset root)");
  const std::string root = tumvie || mvsec ? a.data : a.benchmark;
  nlohmann::json tj;
  if (tumvie) {
    tj = tumvie_tasks(root, a.tasks_per_sequence, a.window_us, a.frame_step, a.calibration);
  } else if (mvsec) {
    std::vector<std::string> seqs;
    std::stringstream ss(a.sequences);
    for (std::string x; std::getline(ss, x, ',');)
      if (!x.empty()) seqs.push_back(x);
    std::string pairs = a.pairs_dir;
    if (pairs.empty()) {
      const char* sh = std::getenv("EVN_SHARED_DIR");
      pairs = std::string(sh ? sh : "../shared") + "/data/mvsec_rpe";
    }
    tj = mvsec_rpe_tasks(root, seqs, pairs, a.trim0, a.trim1, a.window_us_mvsec, a.rectify);
  } else {
    std::ifstream tf(root + "/tasks.json");
    if (!tf) fail("eval", root, ": no tasks.json (write one with evnexus simulate, or use --benchmark tumvie --data DIR)");
    try {
      tj = nlohmann::json::parse(tf);
    } catch (const std::exception& e) {
      fail("eval", root, "/tasks.json: ", e.what());
    }
  }
  if (tj.value("format", "") != "evnexus-relative-pose-tasks") fail("eval", root, "/tasks.json: not an EvNexus task list");
  if (!a.write_tasks.empty()) {
    const std::string js = tj.dump(1) + "\n";
    write_file_atomic(a.write_tasks, js.data(), js.size());
  }
  if (!a.baseline.empty() && a.baseline != "pseudo-image" && a.baseline != "oracle-frame")
    fail("eval", "unknown --baseline '", a.baseline, "' (pseudo-image or oracle-frame)");
  const EventView view = a.baseline == "pseudo-image"   ? EventView::kPseudoImage
                         : a.baseline == "oracle-frame" ? EventView::kOracleFrame
                                                        : EventView::kBranch;
  const bool pseudo = view != EventView::kBranch;  // no event branch
  // The fast inference path (fused, sparse for events): the same features as the training path.
  // Pairs run in parallel, one network set per pair in flight (the fast networks own their
  // buffers). Reading is the pipeline's serial first stage (I/O in task order, and the Rectifier's
  // map cache needs no lock); each pair's own work is isolated so a waiting thread never picks up another pair's
  // half-done kernels (they share per-thread scratch). Results land by index: deterministic.
  nlohmann::json image_prov, event_prov;
  auto sp_net = load_superpoint_weights(a.image_weights, &image_prov);
  std::unique_ptr<nn::EventBranch> eb_net =
      pseudo ? nullptr : load_event_branch_weights(a.event_weights.empty() ? default_event_weights() : a.event_weights, &event_prov);
  const Precision prec = effective_precision(parse_precision(a.precision, "--precision"));
  const auto& tasks = tj.at("tasks");
  const size_t n = a.limit > 0 ? std::min<size_t>(tasks.size(), static_cast<size_t>(a.limit)) : tasks.size();
  const size_t in_flight = static_cast<size_t>(std::max(1, std::min(num_threads(), static_cast<int>(n))));
  std::vector<Networks> nets(in_flight);
  for (Networks& w : nets) {
    w.sp = std::make_unique<nn::FastSuperPoint>(*sp_net, prec);
    if (eb_net) w.eb = std::make_unique<nn::FastEventBranch>(*eb_net, prec);
  }
  std::mutex pool_mu;
  std::vector<size_t> pool_free(in_flight);
  for (size_t i = 0; i < in_flight; ++i) pool_free[i] = in_flight - 1 - i;
  nn::KeypointOptions ko;
  ko.top_k = a.top_k;
  Rectifier rectifier(root);
  std::vector<Result> res(n);
  if (!a.out.empty()) std::filesystem::create_directories(a.out + "/plots");
  Progress bar("eval", static_cast<int64_t>(n), "pairs");
  size_t next = 0, done = 0;
  using PairPtr = std::shared_ptr<Pair>;
  auto read = [&](tbb::flow_control& fc) -> PairPtr {  // serial, in task order
    if (next >= n) {
      fc.stop();
      return nullptr;
    }
    auto p = std::make_shared<Pair>();
    p->k = next++;
    tbb::this_task_arena::isolate([&] { load_pair(root, tasks[p->k], rectifier, view, *p); });
    return p;
  };
  auto work = [&](PairPtr p) {  // parallel: features, matches, pose, plot
    size_t w;
    {
      std::lock_guard<std::mutex> lk(pool_mu);
      w = pool_free.back();
      pool_free.pop_back();
    }
    tbb::this_task_arena::isolate([&] {
      res[p->k] = evaluate_pair(*p, tasks[p->k], nets[w], ko, view, a.out, static_cast<int>(p->k) < a.plots);
    });
    {
      std::lock_guard<std::mutex> lk(pool_mu);
      pool_free.push_back(w);
    }
    const size_t k = p->k;  // the events and the frame are not needed past here
    *p = Pair();
    p->k = k;
    return p;
  };
  auto report = [&](PairPtr p) { bar.update(static_cast<int64_t>(++done), res[p->k].sequence); };  // serial, in order
  tbb::parallel_pipeline(in_flight, tbb::make_filter<void, PairPtr>(tbb::filter_mode::serial_in_order, read) &
                                        tbb::make_filter<PairPtr, PairPtr>(tbb::filter_mode::parallel, work) &
                                        tbb::make_filter<PairPtr, void>(tbb::filter_mode::serial_in_order, report));
  bar.finish();
  // Summaries per sequence and pooled, AUC in both conventions.
  std::map<std::string, std::vector<double>> groups;
  for (const Result& r : res) {
    groups[r.sequence].push_back(r.err);
    groups["pooled"].push_back(r.err);
  }
  const std::vector<double> th = {5, 10, 20};
  nlohmann::ordered_json summary;
  summary["protocol"] = {
      {"matcher", "mutual nearest neighbour (no ratio, no threshold)"},
      {"keypoints", "top " + std::to_string(a.top_k) + ", NMS radius 4, border 4"},
      {"pose", "OpenCV findEssentialMat on undistorted normalised points, RANSAC 1.0 px / mean focal, 0.999; recoverPose on every 3x3 block, most inliers"},
      {"error", "max(rotation angle, translation angle folded at 90 deg)"},
      {"auc", "trapezoid up to 5/10/20 deg; ei-nexus drops failures, superglue counts them as never recalled"},
      {"event_input", view == EventView::kPseudoImage   ? "SuperPoint on the latest-polarity pseudo-image (baseline)"
                      : view == EventView::kOracleFrame ? "SuperPoint on a grey frame rendered from the event camera at t0 (oracle upper bound)"
                                                        : "event branch on the 16-bin voxel grid + mask"},
      {"image_weights", image_prov}, {"event_weights", pseudo ? nlohmann::json() : event_prov}, {"benchmark", root}};
  size_t rectified = 0;
  for (size_t k = 0; k < n; ++k)
    rectified += tasks[k].contains("event_rectify") || tasks[k].at("event_file").get<std::string>().find('#') != std::string::npos;
  summary["protocol"]["precision"] = precision_name(prec);
  if (a.benchmark == "mvsec-rpe") {
    summary["protocol"]["ground_truth"] =
        "EI-Nexus PoseInterpolator: davis/left/pose read as camera to world (T_world_cam), interpolated at the two "
        "depth timestamps (translation linear, rotation slerp) and inverted; T_0to1 = pose1 inv(pose0) = inv(P1) P0";
    summary["protocol"]["event_window"] = "[image_ts - " + std::to_string(a.window_us_mvsec / 1000) +
                                          " ms, image_ts] of view 0's image, an event at image_ts included";
  }
  summary["protocol"]["rectification"] =
      rectified == 0 ? "none (raw events and frames)"
                     : std::to_string(rectified) + " of " + std::to_string(n) +
                           " pairs rectified (EI-Nexus MVSEC_rectify.py: its _rectified.h5, or events through the "
                           "forward x/y maps kept 0 <= x < W - 1 and frames remapped bilinearly); K stays cam0's "
                           "unrectified intrinsics";
  std::printf("%-18s %6s %8s %8s %7s | %6s %6s %6s | %6s %6s %6s\n", "sequence", "pairs", "matches", "inl.rat", "fail",
              "AUC5", "AUC10", "AUC20", "sg@5", "sg@10", "sg@20");
  for (const auto& [name, errs] : groups) {
    double matches = 0, inl = 0;
    int64_t fails = 0, cnt = 0;
    for (const Result& r : res)
      if (name == "pooled" || r.sequence == name) {
        ++cnt;
        matches += static_cast<double>(r.matches);
        if (r.matches > 0) inl += static_cast<double>(r.inliers) / static_cast<double>(r.matches);
        fails += !std::isfinite(r.err);
      }
    const auto ei = geometry::pose_auc(errs, th, true), sg = geometry::pose_auc(errs, th, false);
    std::printf("%-18s %6lld %8.1f %8.3f %7lld | %6.2f %6.2f %6.2f | %6.2f %6.2f %6.2f\n", name.c_str(),
                static_cast<long long>(cnt), matches / cnt, inl / cnt, static_cast<long long>(fails), 100 * ei[0],
                100 * ei[1], 100 * ei[2], 100 * sg[0], 100 * sg[1], 100 * sg[2]);
    summary["groups"][name] = {{"pairs", cnt}, {"mean_matches", matches / cnt}, {"mean_inlier_ratio", inl / cnt},
                               {"failures", fails}, {"auc_einexus", ei}, {"auc_superglue", sg}};
  }
  if (!a.out.empty()) {
    std::string csv = "id,sequence,keypoints_event,keypoints_frame,matches,inliers,success,err_R_deg,err_t_deg,err_deg\n";
    char line[256];
    for (const Result& r : res) {
      std::snprintf(line, sizeof line, "%lld,%s,%lld,%lld,%lld,%lld,%d,%.6g,%.6g,%.6g\n", static_cast<long long>(r.id),
                    r.sequence.c_str(), static_cast<long long>(r.kp0), static_cast<long long>(r.kp1),
                    static_cast<long long>(r.matches), static_cast<long long>(r.inliers), r.success ? 1 : 0, r.err_R,
                    r.err_t, r.err);
      csv += line;
    }
    write_file_atomic(a.out + "/results.csv", csv.data(), csv.size());
    const std::string js = summary.dump(2) + "\n";
    write_file_atomic(a.out + "/summary.json", js.data(), js.size());
    plot_curves(a.out + "/pose_error_curves.png", {groups.begin(), groups.end()});
    std::printf("wrote %s/{results.csv, summary.json, pose_error_curves.png, plots/}\n", a.out.c_str());
  }
  return 0;
}

// err_deg of every row of an eval results.csv (failures as written: inf or nan).
std::vector<double> read_result_errors(const std::string& path) {
  const std::vector<char> bytes = read_file(path);
  std::stringstream in(std::string(bytes.begin(), bytes.end()));
  std::string line;
  if (!std::getline(in, line)) fail("eval-curves", path, ": empty (expected evnexus eval's results.csv)");
  std::vector<std::string> head;
  for (std::stringstream hs(line); std::getline(hs, line, ',');) head.push_back(line);
  const auto col = std::find(head.begin(), head.end(), "err_deg");
  if (col == head.end()) fail("eval-curves", path, ": no err_deg column in the header (expected evnexus eval's results.csv)");
  const size_t c = static_cast<size_t>(col - head.begin());
  std::vector<double> errs;
  for (int64_t row = 2; std::getline(in, line); ++row) {
    if (line.empty()) continue;
    std::vector<std::string> cells;
    for (std::stringstream ls(line); std::getline(ls, line, ',');) cells.push_back(line);
    if (cells.size() != head.size())
      fail("eval-curves", path, ": line ", row, " has ", cells.size(), " fields, the header ", head.size());
    char* end = nullptr;
    const double v = std::strtod(cells[c].c_str(), &end);
    if (end == cells[c].c_str() || *end != '\0' || v < 0)
      fail("eval-curves", path, ": line ", row, ": err_deg '", cells[c], "' is not a pose error in degrees (or inf/nan)");
    errs.push_back(v);
  }
  if (errs.empty()) fail("eval-curves", path, ": no result rows");
  return errs;
}

struct CurvesArgs {
  std::vector<std::string> results;
  std::string out;
};

int run_eval_curves(const CurvesArgs& a) {
  std::vector<std::pair<std::string, std::string>> results;
  for (const std::string& r : a.results) {
    const size_t eq = r.find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == r.size())
      fail("eval-curves", "--results '", r, "': expected LABEL=RESULTS_CSV");
    results.emplace_back(r.substr(0, eq), r.substr(eq + 1));
  }
  write_pose_error_curves(a.out, results, true);
  std::printf("wrote %s (legend: label and AUC@20 in %%, EI-Nexus convention)\n", a.out.c_str());
  return 0;
}

}  // namespace

void write_pose_error_curves(const std::string& png, const std::vector<std::pair<std::string, std::string>>& results,
                             bool print_table) {
  std::vector<std::pair<std::string, std::vector<double>>> groups;
  if (print_table)
    std::printf("%-28s %6s %7s | %6s %6s %6s | %6s %6s %6s\n", "label", "pairs", "fail", "AUC5", "AUC10", "AUC20", "sg@5",
                "sg@10", "sg@20");
  for (const auto& [label, csv] : results) {
    std::vector<double> errs = read_result_errors(csv);
    const auto ei = geometry::pose_auc(errs, {5, 10, 20}, true), sg = geometry::pose_auc(errs, {5, 10, 20}, false);
    const auto fails = std::count_if(errs.begin(), errs.end(), [](double e) { return !std::isfinite(e); });
    if (print_table)
      std::printf("%-28s %6zu %7lld | %6.2f %6.2f %6.2f | %6.2f %6.2f %6.2f\n", label.c_str(), errs.size(),
                  static_cast<long long>(fails), 100 * ei[0], 100 * ei[1], 100 * ei[2], 100 * sg[0], 100 * sg[1], 100 * sg[2]);
    char legend[96];
    std::snprintf(legend, sizeof legend, "%s %.2f", label.c_str(), 100 * ei[2]);
    groups.emplace_back(legend, std::move(errs));
  }
  plot_curves(png, groups, true);
}

void add_eval_curves_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<CurvesArgs>();
  auto* c = app.add_subcommand("eval-curves", "Pose-error curves of several evaluations on one PNG (one line per "
                                              "results.csv of evnexus eval, pooled), with their AUC@5/10/20 as a table");
  c->add_option("--results", a->results, "LABEL=RESULTS_CSV, once per line drawn, in legend order")->required();
  c->add_option("--out", a->out, "the PNG to write")->required();
  c->callback([a, &rc] { rc = run_eval_curves(*a); });
}

void add_eval_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<EvalArgs>();
  auto* c = app.add_subcommand("eval", "Relative-pose evaluation (AUC@5/10/20, both conventions) of event-to-image "
                                       "matching on a task list (evnexus simulate writes one)");
  c->add_option("--benchmark", a->benchmark, "a dataset directory holding tasks.json, or 'tumvie' / 'mvsec-rpe' (with --data)")->required();
  c->add_option("--data", a->data, "tumvie / mvsec-rpe: the dataset root (TUM-VIE: sequences and camera-calibration*.json; MVSEC: <seq>_data.hdf5, "
                                "<seq>_gt.hdf5, the camchain yaml and x/y maps)")
      ->check(CLI::ExistingDirectory);
  c->add_option("--tasks-per-sequence", a->tasks_per_sequence, "tumvie: frames evaluated per sequence, evenly spread")
      ->capture_default_str();
  c->add_option("--frame-step", a->frame_step, "tumvie: pair the events ending at frame k with frame k + N (0: the same "
                                               "instant, the benchmark)")
      ->capture_default_str();
  c->add_option("--calibration", a->calibration, "tumvie: camera-calibration*.json in --data to use for every sequence "
                                                 "(default: calibration.txt beside the events, else the only one)");
  c->add_option("--window-us", a->window_us, "tumvie: event window before each frame (METHOD A3: 20 ms)")->capture_default_str();
  c->add_option("--sequences", a->sequences, "mvsec-rpe: comma-separated sequences (<seq>_data.hdf5, <seq>_gt.hdf5 in --data)")
      ->capture_default_str();
  c->add_option("--pairs-dir", a->pairs_dir, "mvsec-rpe: directory of <seq>_final_indices.txt (default $EVN_SHARED_DIR or "
                                             "../shared, data/mvsec_rpe)");
  c->add_option("--trim-start", a->trim0, "mvsec-rpe: depth frames dropped at the start (MVSECDataset: 20)")->capture_default_str();
  c->add_option("--trim-end", a->trim1, "mvsec-rpe: depth frames dropped at the end (MVSECDataset: 40)")->capture_default_str();
  c->add_option("--write-tasks", a->write_tasks, "also write the task list evaluated (built for tumvie / mvsec-rpe) as JSON");
  c->add_option("--mvsec-window-us", a->window_us_mvsec, "mvsec-rpe: event window before view 0's image")->capture_default_str();
  c->add_option("--rectify", a->rectify, "mvsec-rpe: rectify events (x/y maps) and images like EI-Nexus: auto (when the "
                                         "camchain has cam0's rectification), on (required), off")
      ->check(CLI::IsMember({"auto", "on", "off"}))
      ->capture_default_str();
  c->add_option("--image-weights", a->image_weights,
                "SuperPoint weights (.pth or .safetensors; default: weights/superpoint_evnexus.safetensors, EvNexus' own "
                "teacher; superpoint_v1.pth switches to the original)")
      ->check(CLI::ExistingFile);
  c->add_option("--event-weights", a->event_weights, "event-branch weights (.safetensors; default weights/event_pretrained.safetensors)")->check(CLI::ExistingFile);
  c->add_option("--baseline", a->baseline,
                 "pseudo-image: SuperPoint on the latest-polarity image instead of the event branch; oracle-frame: "
                 "SuperPoint on the event camera's rendered frame (simulate --oracle-frames), the upper bound");
  c->add_option("--top-k", a->top_k, "keypoints per view")->capture_default_str();
  c->add_option("--plots", a->plots, "match plots for the first N pairs")->capture_default_str();
  c->add_option("--limit", a->limit, "evaluate only the first N tasks (0: all)");
  c->add_option("--threads", a->threads, "threads (default: all cores)");
  c->add_option("--precision", a->precision, "networks' convolution precision: fp32 (default) | bf16")
      ->check(CLI::IsMember({"fp32", "bf16"}))->capture_default_str();
  c->add_option("--out", a->out, "directory for results.csv, summary.json, pose_error_curves.png and plots/");
  c->callback([a, &rc] { rc = run_eval(*a); });
}

}  // namespace evn::tools
