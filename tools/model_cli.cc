#include "tools/model_cli.h"

#include "events/h5_api.h"  // HDF5, loaded on first use

#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <nlohmann/json.hpp>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <ctime>
#include <sys/resource.h>
#include <unistd.h>

#include "core/error.h"
#include "core/cpu_peak.h"
#include "core/file_io.h"
#include "core/npy.h"
#include "core/parallel.h"
#include "core/pth.h"
#include "core/safetensors.h"
#include "events/pseudo_image.h"
#include "events/readers.h"
#include "events/voxel_grid.h"
#include "geometry/image_mat.h"
#include "geometry/matching.h"
#include "nn/inference.h"
#ifdef EVN_HAVE_ONNX
#include "tools/onnx_export.h"
#endif
#include "nn/keypoints.h"

namespace evn::tools {

namespace {

struct ExtractArgs {
  std::string model = "superpoint", weights, image, events, out, h5;
  int64_t t0 = 0, t1 = 0;
  int top_k = 1024, threads = 0;
  bool dense = false, timings = false;
  std::string precision = "fp32";
};

// Where an extraction's wall time goes, phase by phase (extract --timings). The first row, exec to
// main (the dynamic loader, libraries' static initialisers), comes from /proc/self/stat at the
// kernel's clock-tick resolution (10 ms).
class PhaseTimer {
 public:
  PhaseTimer() : last_(Clock::now()) {
    std::ifstream f("/proc/self/stat");
    std::string s((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    const size_t r = s.rfind(')');  // the command name may hold spaces; fields follow its ')'
    std::istringstream is(r == std::string::npos ? std::string() : s.substr(r + 2));
    std::string field;
    for (int i = 3; i <= 22 && is >> field; ++i)
      if (i == 22) {  // starttime: clock ticks since boot
        timespec b{};
        clock_gettime(CLOCK_BOOTTIME, &b);
        const double start = std::stod(field) / static_cast<double>(sysconf(_SC_CLK_TCK));
        startup_ = std::max(0.0, static_cast<double>(b.tv_sec) + 1e-9 * static_cast<double>(b.tv_nsec) - start);
      }
  }
  // Wall seconds and page faults (first touches of fresh memory: this VM's costliest memory
  // operation, ~2.5 ms per MB of 4 KiB pages) since the previous mark.
  void mark(const char* phase) {
    const auto now = Clock::now();
    const long f = minor_faults();
    rows_.push_back({phase, std::chrono::duration<double>(now - last_).count(), f - faults_});
    last_ = now;
    faults_ = f;
  }
  void print() const {
    double total = startup_;
    for (const auto& r : rows_) total += r.seconds;
    std::fprintf(stderr, "%-34s %9s %6s %12s\n", "phase", "seconds", "share", "page faults");
    auto row = [&](const std::string& n, double t, long f) {
      std::fprintf(stderr, "%-34s %9.3f %5.1f%% %12ld\n", n.c_str(), t, 100 * t / total, f);
    };
    row("exec to main (loader, static init)", startup_, startup_faults_);
    for (const auto& r : rows_) row(r.name, r.seconds, r.faults);
    std::fprintf(stderr, "%-34s %9.3f\n", "total", total);
  }

 private:
  using Clock = std::chrono::steady_clock;
  struct Row {
    std::string name;
    double seconds;
    long faults;
  };
  static long minor_faults() {
    rusage u{};
    getrusage(RUSAGE_SELF, &u);
    return u.ru_minflt;
  }
  Clock::time_point last_;
  double startup_ = 0;
  long faults_ = minor_faults(), startup_faults_ = faults_;
  std::vector<Row> rows_;
};

}  // namespace

Tensor gray_tensor(const cv::Mat& g) {
  Tensor t = Tensor::empty({g.rows, g.cols});  // every value written below
  for (int y = 0; y < g.rows; ++y)
    for (int x = 0; x < g.cols; ++x) t[static_cast<int64_t>(y) * g.cols + x] = g.at<uint8_t>(y, x) / 255.f;
  return t;
}

namespace {

// What identifies a safetensors weights file (its metadata, weights_metadata in nn/module.h).
nlohmann::json safetensors_provenance(const std::string& w, const SafeTensors& st) {
  nlohmann::json p = {{"file", w}, {"format", "safetensors"}};
  for (const char* k : {"architecture", "recipe_sha1", "evnexus_version", "recipe"})
    if (auto it = st.metadata().find(k); it != st.metadata().end()) p[k] = it->second;
  return p;
}

void check_architecture(const std::string& w, const SafeTensors& st, const std::string& want) {
  auto it = st.metadata().find("architecture");
  if (it != st.metadata().end() && it->second != want)
    fail("extract", w, ": metadata says architecture '", it->second, "', expected '", want, "'");
}

}  // namespace

std::string shipped_weights(const std::string& name) {
  for (const std::string& p : {"weights/" + name, std::string(EVN_SOURCE_DIR) + "/weights/" + name})
    if (std::filesystem::exists(p)) return p;
  return "";
}

std::string default_superpoint_weights() {
  if (std::string p = shipped_weights("superpoint_evnexus.safetensors"); !p.empty()) return p;
  fail("weights", "weights/superpoint_evnexus.safetensors not found (the teacher EvNexus trains: weights/README.md); "
       "pass --image-weights / --weights, e.g. the original superpoint_v1.pth");
}

std::string default_event_weights() {
  if (std::string p = shipped_weights("event_pretrained.safetensors"); !p.empty()) return p;
  fail("weights", "weights/event_pretrained.safetensors not found (the stage-1 event branch: weights/README.md); "
       "pass --event-weights W (eval) or --set init=W (train distill), or train one with evnexus train pretrain");
}

std::unique_ptr<nn::SuperPoint> load_superpoint_weights(const std::string& path, nlohmann::json* provenance) {
  const std::string w = path.empty() ? default_superpoint_weights() : path;
  Rng rng(0);
  auto net = std::make_unique<nn::SuperPoint>(rng);
  if (w.size() > 4 && (w.compare(w.size() - 4, 4, ".pth") == 0 || w.compare(w.size() - 3, 3, ".pt") == 0)) {
    const PthFile f = load_pth(w);
    if (f.original_superpoint)
      std::fprintf(stderr, "[extract] %s is the original MagicLeap superpoint_v1.pth (git blob %s)\n", w.c_str(),
                   f.git_blob_id.c_str());
    net->load_pth(f);
    if (provenance)
      *provenance = {{"file", w}, {"format", "pytorch-pth"}, {"git_blob_id", f.git_blob_id},
                     {"original_superpoint_v1", f.original_superpoint}};
  } else {
    const SafeTensors st = SafeTensors::load(w);
    check_architecture(w, st, "superpoint");
    try {
      net->load_state_dict(st);
    } catch (const Error& e) {
      throw Error(std::string(e.what()) + " (file " + w + ")");
    }
    if (provenance) *provenance = safetensors_provenance(w, st);
  }
  return net;
}

std::unique_ptr<nn::EventBranch> load_event_branch_weights(const std::string& w, nlohmann::json* provenance) {
  {
    std::ifstream f(w, std::ios::binary);
    // safetensors: an 8-byte header length, then the JSON header ('{'). Only without that shape are
    // PyTorch's zip (PK) and legacy pickle (0x80, protocol 2-5) signatures told apart: a header
    // length whose low byte is 0x80 is a valid safetensors file.
    char head[9] = {0};
    f.read(head, 9);
    const bool safetensors = f.gcount() == 9 && head[8] == '{';
    const auto b0 = static_cast<uint8_t>(head[0]), b1 = static_cast<uint8_t>(head[1]);
    if (!safetensors && (std::memcmp(head, "PK\x03\x04", 4) == 0 || (b0 == 0x80 && b1 >= 2 && b1 <= 5)))
      fail("extract", w, ": a PyTorch checkpoint; event-branch weights are EvNexus .safetensors (from training)");
  }
  const SafeTensors st = SafeTensors::load(w);
  check_architecture(w, st, "event");
  nn::EventBranchOptions o;
  if (!st.has("backbone.l1.0.0.weight")) fail("extract", w, ": not event-branch weights (no backbone.l1.0.0.weight)");
  o.in_channels = st.get("backbone.l1.0.0.weight").shape()[1];
  o.latent_adapter = st.has("latent_adapter.0.weight");
  Rng rng(0);
  auto net = std::make_unique<nn::EventBranch>(o, rng);
  net->load_state_dict(st);
  if (provenance) *provenance = safetensors_provenance(w, st);
  return net;
}

namespace {

Tensor load_gray(const std::string& path) {
  Image8 g = read_image(path, ImageRead::kGray);
  return gray_tensor(cv::Mat(g.height, g.width, CV_8UC1, g.pixels.data()));
}

// hloc features.h5: /<name>/{keypoints [N,2] f32, descriptors [D,N] f32, scores [N] f32, image_size [2] i64 (w, h)}.
void write_hloc_h5(const std::string& path, const std::string& name, const nn::Features& f) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  const hid_t file = std::filesystem::exists(path) ? H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT)
                                                   : H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
  if (file < 0) fail("extract", path, ": cannot open or create the HDF5 file");
  if (H5Lexists(file, name.c_str(), H5P_DEFAULT) > 0) H5Ldelete(file, name.c_str(), H5P_DEFAULT);
  const hid_t g = H5Gcreate2(file, name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
  auto put = [&](const char* ds, hid_t type, hid_t mem, const void* data, std::vector<hsize_t> dims) {
    const hid_t sp = H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr);
    const hid_t d = H5Dcreate2(g, ds, type, sp, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
    const bool ok = d >= 0 && H5Dwrite(d, mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) >= 0;
    if (d >= 0) H5Dclose(d);
    H5Sclose(sp);
    if (!ok) fail("extract", path, ": writing ", name, "/", ds, " failed");
  };
  const hsize_t n = static_cast<hsize_t>(f.kp.keypoints.shape()[0]), D = static_cast<hsize_t>(f.kp.descriptors.shape()[1]);
  std::vector<float> dt(static_cast<size_t>(n * D));  // hloc stores descriptors transposed, [D, N]
  for (hsize_t i = 0; i < n; ++i)
    for (hsize_t c = 0; c < D; ++c) dt[c * n + i] = f.kp.descriptors[static_cast<int64_t>(i * D + c)];
  const int64_t size[2] = {f.width, f.height};
  put("keypoints", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, f.kp.keypoints.data(), {n, 2});
  put("descriptors", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, dt.data(), {D, n});
  put("scores", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, f.kp.scores.data(), {n});
  put("image_size", H5T_STD_I64LE, H5T_NATIVE_INT64, size, {2});
  H5Gclose(g);
  H5Fclose(file);
}

int run_extract(const ExtractArgs& a) {
  PhaseTimer timer;
  prefer_huge_pages_for_heap();  // one shot: fresh 4 KiB pages were a quarter of the wall time
  set_num_threads(a.threads);
  if (a.image.empty() == a.events.empty()) fail("extract", "give exactly one of --image or --events");
  nn::KeypointOptions ko;
  ko.top_k = a.top_k;
  const Precision prec = effective_precision(parse_precision(a.precision, "--precision"));
  nn::Features f;
  SafeTensors st;
  auto& md = st.metadata();
  md["format"] = "evnexus-features";
  md["version"] = "1";
  md["model"] = a.model;
  md["weights"] = a.weights;
  md["conventions"] = "keypoints (x, y) pixels, integer at pixel centres; descriptors L2-normalised; LightGlue sampling";
  md["precision"] = precision_name(prec);
  if (a.model == "superpoint") {
    if (a.image.empty()) fail("extract", "--model superpoint needs --image (for events use --model event)");
    nlohmann::json prov;
    const Tensor gray = load_gray(a.image);
    timer.mark("image (read, decode)");
    auto net = load_superpoint_weights(a.weights, &prov);
    md["weights_provenance"] = prov.dump();
    timer.mark("weights (read)");
    // The embedded path (same features, no tape), its buffers faulted in beside the packing.
    const Padding pad = pad_to_multiple(gray.dim(0), gray.dim(1), 8);
    nn::FastSuperPoint fast(*net, prec, gray.dim(0) + pad.top + pad.bottom, gray.dim(1) + pad.left + pad.right);
    // The post-processing's maps then take the network's resident pages (bounded cache: cut or
    // moved blocks), not fresh ones.
    fast.set_one_shot(true);
    set_block_cache_bounded(true);
    timer.mark("weights (pack; buffers beside)");
    f = nn::extract_superpoint(fast, gray, ko, [&](const char* p) { timer.mark(p); });
    md["image"] = std::filesystem::absolute(a.image).string();
  } else if (a.model == "event") {
    if (a.events.empty()) fail("extract", "--model event needs --events FILE --t0 US --t1 US");
    if (a.t1 <= a.t0) fail("extract", "window [", a.t0, ", ", a.t1, ") us is empty");
    nlohmann::json prov;
    if (a.weights.empty()) fail("extract", "--weights is required for the event branch");
    auto net = load_event_branch_weights(a.weights, &prov);
    md["weights_provenance"] = prov.dump();
    nn::FastEventBranch fast(*net, prec);
    timer.mark("weights (read, pack)");
    const events::EventStream ev = events::read_event_file(a.events, a.t0, a.t1);
    events::VoxelGridOptions vo;
    vo.bins = static_cast<int>(net->options().in_channels) - 1;
    const Tensor in = events::voxel_grid(ev, vo);
    timer.mark("events (read, voxel grid)");
    f = nn::extract_events(fast, in, ko, true, [&](const char* p) { timer.mark(p); });
    md["events"] = std::filesystem::absolute(a.events).string();
    md["t0_us"] = std::to_string(a.t0);
    md["t1_us"] = std::to_string(a.t1);
  } else {
    fail("extract", "unknown --model '", a.model, "' (superpoint or event)");
  }
  md["width"] = std::to_string(f.width);
  md["height"] = std::to_string(f.height);
  st.put("keypoints", f.kp.keypoints);
  st.put("scores", f.kp.scores);
  st.put("descriptors", f.kp.descriptors);
  if (a.dense) {
    st.put("logits", f.logits);
    st.put("score_map", f.score_map);
    st.put("descriptor_map", f.descriptor_map);
  }
  st.save(a.out);
  if (!a.h5.empty())
    write_hloc_h5(a.h5, std::filesystem::path(a.image.empty() ? a.events : a.image).filename().string(), f);
  timer.mark("write");
  std::printf("%lld keypoints (%dx%d) -> %s\n", static_cast<long long>(f.kp.keypoints.shape()[0]), f.width, f.height,
              a.out.c_str());
  if (a.timings) timer.print();
  return 0;
}

// The picture a feature file was computed from: the image, or the events' latest-polarity render.
cv::Mat source_picture(const SafeTensors& st, const std::string& path) {
  const auto& md = st.metadata();
  if (md.count("image")) {
    try {
      return geometry::read_image_mat(md.at("image"), ImageRead::kColor);
    } catch (const std::exception&) {  // moved or deleted since: the events' render, else a blank canvas
    }
  }
  if (md.count("events")) {
    const events::EventStream ev =
        events::read_event_file(md.at("events"), std::stoll(md.at("t0_us")), std::stoll(md.at("t1_us")));
    const std::vector<uint8_t> bgr = events::latest_polarity_bgr(ev);
    return cv::Mat(ev.height, ev.width, CV_8UC3, const_cast<uint8_t*>(bgr.data())).clone();
  }
  const int w = md.count("width") ? std::stoi(md.at("width")) : 640, h = md.count("height") ? std::stoi(md.at("height")) : 480;
  std::fprintf(stderr, "[match] %s: source picture unavailable, plotting on black\n", path.c_str());
  return cv::Mat(h, w, CV_8UC3, cv::Scalar(0, 0, 0));
}

struct MatchArgs {
  std::string a, b, out, plot;
  double ratio = 0, min_sim = -2;
};

int run_match(const MatchArgs& m) {
  const SafeTensors A = SafeTensors::load(m.a), B = SafeTensors::load(m.b);
  for (const auto* s : {&A, &B})
    if (!s->has("descriptors") || !s->has("keypoints"))
      fail("match", (s == &A ? m.a : m.b), ": not a feature file (needs keypoints and descriptors; see evnexus extract)");
  geometry::MatchOptions o;
  o.ratio = m.ratio;
  o.min_similarity = m.min_sim;
  const Tensor ka = A.get("keypoints"), kb = B.get("keypoints");
  const geometry::Matches mt = geometry::match_mnn(A.get("descriptors"), B.get("descriptors"), o);
  const int64_t n = static_cast<int64_t>(mt.size());
  TensorT<int64_t> idx({n, 2});
  Tensor sim({n});
  for (int64_t k = 0; k < n; ++k) {
    idx[2 * k] = mt.idx0[static_cast<size_t>(k)];
    idx[2 * k + 1] = mt.idx1[static_cast<size_t>(k)];
    sim[k] = mt.similarity[static_cast<size_t>(k)];
  }
  SafeTensors out;
  out.put_i64("matches", idx);
  out.put("similarity", sim);
  out.metadata() = {{"format", "evnexus-matches"}, {"features0", m.a}, {"features1", m.b}, {"matcher", "mutual nearest neighbour"}};
  out.save(m.out);
  std::printf("%lld matches (%lld x %lld keypoints) -> %s\n", static_cast<long long>(n),
              static_cast<long long>(ka.shape()[0]), static_cast<long long>(kb.shape()[0]), m.out.c_str());
  if (!m.plot.empty()) {
    cv::Mat p0 = source_picture(A, m.a), p1 = source_picture(B, m.b);
    const int H = std::max(p0.rows, p1.rows);
    cv::Mat canvas(H, p0.cols + p1.cols, CV_8UC3, cv::Scalar(0, 0, 0));
    p0.copyTo(canvas(cv::Rect(0, 0, p0.cols, p0.rows)));
    p1.copyTo(canvas(cv::Rect(p0.cols, 0, p1.cols, p1.rows)));
    for (int64_t k = 0; k < n; ++k) {
      const int64_t i = mt.idx0[static_cast<size_t>(k)], j = mt.idx1[static_cast<size_t>(k)];
      const cv::Point a(static_cast<int>(ka[2 * i]), static_cast<int>(ka[2 * i + 1]));
      const cv::Point b(static_cast<int>(kb[2 * j]) + p0.cols, static_cast<int>(kb[2 * j + 1]));
      const double s = std::clamp((mt.similarity[static_cast<size_t>(k)] - 0.5) / 0.5, 0.0, 1.0);  // red low, green high
      const cv::Scalar c(0, 255 * s, 255 * (1 - s));
      cv::line(canvas, a, b, c, 1, cv::LINE_AA);
      cv::circle(canvas, a, 2, c, -1, cv::LINE_AA);
      cv::circle(canvas, b, 2, c, -1, cv::LINE_AA);
    }
    geometry::write_png(m.plot, canvas);
    std::printf("plot -> %s\n", m.plot.c_str());
  }
  return 0;
}

// bench infer --perturb: every conv weight (the 4-d parameters) times (1 + eps u), u uniform in
// [-1, 1], from a fixed seed: a perturbation of known size to set bf16's agreement against.
void perturb_conv_weights(nn::Module& m, double eps) {
  Rng rng(7);
  for (auto& [name, prm] : m.named_parameters()) {
    Tensor& v = prm->var.value();
    if (v.ndim() != 4) continue;
    for (int64_t i = 0; i < v.numel(); ++i) v[i] = static_cast<float>(v[i] * (1 + eps * rng.uniform(-1, 1)));
  }
}

// The network's input and outputs as the exported ONNX graph names and shapes them (batch 1).
void save_io(const std::string& dir, const Tensor& x, const nn::InferenceOutput& out) {
  std::filesystem::create_directories(dir);
  auto batched = [](const Tensor& t) { return t.reshape({1, t.dim(0), t.dim(1), t.dim(2)}); };
  npy_save(dir + "/input.npy", batched(x));
  npy_save(dir + "/features.npy", batched(out.features));
  npy_save(dir + "/logits.npy", batched(out.logits));
  npy_save(dir + "/descriptors.npy", batched(out.descriptors));
}

}  // namespace

void add_infer_bench(CLI::App* bench, int& rc) {
  struct InferArgs {
    std::string model = "event";
    int64_t height = 260, width = 346;
    double density = 1.0;
    int repeats = 5, threads = 0;
    bool dense = false, json = false, peak = false, uncentred = false;
    double perturb = 0;
    std::string precision = "fp32", weights, image, save_io;
  };
  auto a = std::make_shared<InferArgs>();
  auto* c = bench->add_subcommand("infer", "Time the fast inference path (no tape) of either network at one size; for the "
                                           "event branch, on a random input with the given fraction of active pixels");
  c->add_option("--model", a->model, "event or superpoint")->check(CLI::IsMember({"event", "superpoint"}))->capture_default_str();
  c->add_option("--height", a->height, "input height (padded to a multiple of 8)")->capture_default_str();
  c->add_option("--width", a->width, "input width")->capture_default_str();
  c->add_option("--density", a->density, "event: fraction of pixels with events (1: all)")->capture_default_str();
  c->add_flag("--dense", a->dense, "event: the dense kernel even where the input is sparse");
  c->add_option("--precision", a->precision, "fp32 | bf16; bf16 also reports its agreement with fp32 on the same input "
                                             "(share of top-1024 keypoints within 1 px, descriptor cosine)")
      ->check(CLI::IsMember({"fp32", "bf16"}))->capture_default_str();
  c->add_option("--weights", a->weights, "weights to time and compare (default: random PyTorch-default init, seed 1)")
      ->check(CLI::ExistingFile);
  c->add_option("--image", a->image, "superpoint: a photograph as the input (resized to --height x --width; default: "
                                     "uniform noise)")->check(CLI::ExistingFile);
  c->add_option("--repeats", a->repeats, "timed runs (median), after one warm-up")->capture_default_str();
  c->add_option("--threads", a->threads, "threads (default: all cores)");
  c->add_flag("--uncentred", a->uncentred, "bf16: round every layer's input as it is, not centred on its channels' "
                                           "means (set_centred(false): the bf16 path before 2026-12-25, to compare)");
  c->add_option("--save-io", a->save_io, "write the input and this run's outputs to DIR as float32 .npy in the exported "
                                         "ONNX graph's layout: input [1, C, H, W], features, logits, descriptors "
                                         "[1, C, H/8, W/8] (to run another runtime on the same input)");
  c->add_option("--perturb", a->perturb, "also report the agreement of fp32 with fp32 on a copy of the weights, each conv "
                                         "weight times (1 + EPS u), u uniform in [-1, 1] (seed 7): how far the agreement "
                                         "measure moves under a rounding of known size (bf16 rounds each operand by up to "
                                         "2^-9, 0.2%)")->check(CLI::Range(0.0, 0.5));
  c->add_flag("--peak", a->peak, "also measure the fp32 FMA peak on these threads (about 1 s) and report the share of it");
  c->add_flag("--json", a->json, "print one JSON object");
  c->callback([a, &rc] {
    set_num_threads(a->threads);
    Rng rng(1);
    const Precision prec = effective_precision(parse_precision(a->precision, "--precision"));
    const int64_t H = (a->height + 7) / 8 * 8, W = (a->width + 7) / 8 * 8;
    std::vector<double> secs;
    double gflop = 0, first_fraction = 1;
    std::vector<double> fractions;
    auto time_it = [&](const std::function<void()>& f) {
      f();
      for (int r = 0; r < a->repeats; ++r) {
        const auto t0 = std::chrono::steady_clock::now();
        f();
        secs.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
      }
    };
    nn::KeypointOptions ko;  // the extractors' defaults: top 1024
    std::optional<nn::FeatureAgreement> agree, perturbed;
    if (a->model == "event") {
      std::unique_ptr<nn::EventBranch> net = a->weights.empty()
                                                 ? std::make_unique<nn::EventBranch>(nn::EventBranchOptions(), rng)
                                                 : load_event_branch_weights(a->weights);
      net->eval();
      nn::FastEventBranch fast(*net, prec);
      fast.set_centred(!a->uncentred);
      // Events lie on edges: activity along random line segments (2 px wide) until the density
      // is reached; density 1 fills every pixel.
      Tensor x({17, H, W});
      std::vector<uint8_t> on(static_cast<size_t>(H * W), a->density >= 1 ? 1 : 0);
      int64_t count = a->density >= 1 ? H * W : 0;
      while (count < static_cast<int64_t>(a->density * static_cast<double>(H * W))) {
        const double x0 = rng.uniform(0, W), y0 = rng.uniform(0, H), ang = rng.uniform(0, M_PI), len = rng.uniform(10, 60);
        for (double s = 0; s < len; s += 0.5)
          for (int d = 0; d < 2; ++d) {
            const int64_t px = static_cast<int64_t>(x0 + s * std::cos(ang) - d * std::sin(ang)),
                          py = static_cast<int64_t>(y0 + s * std::sin(ang) + d * std::cos(ang));
            if (px < 0 || py < 0 || px >= W || py >= H || on[static_cast<size_t>(py * W + px)]) continue;
            on[static_cast<size_t>(py * W + px)] = 1;
            ++count;
          }
      }
      for (int64_t p = 0; p < H * W; ++p) {
        if (!on[static_cast<size_t>(p)]) continue;
        for (int64_t ch = 0; ch < 16; ++ch) x[ch * H * W + p] = static_cast<float>(rng.normal());
        x[16 * H * W + p] = 1;
      }
      nn::SparseStats st;
      time_it([&] { fast.run(x, !a->dense, &st); });
      if (!a->save_io.empty()) save_io(a->save_io, x, fast.run(x, !a->dense));
      first_fraction = st.computed_fraction.empty() ? 1 : st.computed_fraction[0];
      fractions = st.computed_fraction;
      gflop = net->forward_flops(1, H, W) * 1e-9;
      if (prec == Precision::kBf16 || a->perturb > 0) {  // both measured against the same fp32 run
        nn::FastEventBranch ref(*net, Precision::kFp32);
        const nn::Features rf = nn::extract_events(ref, x, ko, !a->dense);
        if (prec == Precision::kBf16) agree = nn::feature_agreement(rf, nn::extract_events(fast, x, ko, !a->dense));
        if (a->perturb > 0) {
          Rng unused(0);
          nn::EventBranch moved(net->options(), unused);
          moved.copy_from(*net);
          perturb_conv_weights(moved, a->perturb);
          moved.eval();
          nn::FastEventBranch other(moved, Precision::kFp32);
          perturbed = nn::feature_agreement(rf, nn::extract_events(other, x, ko, !a->dense));
        }
      }
    } else {
      std::unique_ptr<nn::SuperPoint> net = a->weights.empty() ? std::make_unique<nn::SuperPoint>(rng)
                                                               : load_superpoint_weights(a->weights);
      nn::FastSuperPoint fast(*net, prec);
      fast.set_centred(!a->uncentred);
      Tensor x({1, H, W});
      if (!a->image.empty()) {
        cv::Mat g = geometry::read_image_mat(a->image, ImageRead::kGray), r;
        cv::resize(g, r, cv::Size(static_cast<int>(W), static_cast<int>(H)), 0, 0, cv::INTER_AREA);
        x = gray_tensor(r).reshape({1, H, W});
      } else {
        for (int64_t i = 0; i < x.numel(); ++i) x[i] = static_cast<float>(rng.uniform());
      }
      time_it([&] { fast.run(x); });
      if (!a->save_io.empty()) save_io(a->save_io, x, fast.run(x));
      const int64_t dims[12][3] = {{1, 64, 1}, {64, 64, 1}, {64, 64, 2}, {64, 64, 2}, {64, 128, 4}, {128, 128, 4},
                                   {128, 128, 8}, {128, 128, 8}, {128, 256, 8}, {256, 65, 8}, {128, 256, 8}, {256, 256, 8}};
      for (int i = 0; i < 12; ++i) {
        const double k = (i == 9 || i == 11) ? 1 : 9;
        gflop += 2.0 * dims[i][0] * dims[i][1] * k * (H / dims[i][2]) * (W / dims[i][2]) * 1e-9;
      }
      if (prec == Precision::kBf16 || a->perturb > 0) {  // both measured against the same fp32 run
        nn::FastSuperPoint ref(*net, Precision::kFp32);
        const Tensor g = x.reshape({H, W});
        const nn::Features rf = nn::extract_superpoint(ref, g, ko);
        if (prec == Precision::kBf16) agree = nn::feature_agreement(rf, nn::extract_superpoint(fast, g, ko));
        if (a->perturb > 0) {
          Rng unused(0);
          nn::SuperPoint moved(unused);
          moved.copy_from(*net);
          perturb_conv_weights(moved, a->perturb);
          moved.eval();
          nn::FastSuperPoint other(moved, Precision::kFp32);
          perturbed = nn::feature_agreement(rf, nn::extract_superpoint(other, g, ko));
        }
      }
    }
    std::sort(secs.begin(), secs.end());
    const double med = secs[secs.size() / 2];
    nlohmann::ordered_json j = {{"benchmark", "infer"}, {"model", a->model}, {"height", H}, {"width", W},
                                {"density", a->density}, {"mode", a->model == "event" && !a->dense ? "sparse" : "dense"},
                                {"threads", num_threads()}, {"seconds", med}, {"gflop_dense", gflop},
                                {"gflops_effective", gflop / med}, {"first_layer_computed_fraction", first_fraction}, {"computed_fractions", fractions},
                                {"precision", precision_name(prec)}, {"precision_requested", a->precision}, {"centred", prec == Precision::kBf16 && !a->uncentred},
                                {"weights", a->weights.empty() ? "random (PyTorch default init, seed 1)" : a->weights},
                                {"input", a->model == "superpoint" && !a->image.empty() ? a->image : "random"}};
    if (a->peak) {
      const PeakResult peak = measure_fma_peak(num_threads());
      j["peak_gflops"] = peak.gflops;
      j["peak_gflops_bf16"] = 2 * peak.gflops;  // VDPBF16PS: twice the fp32 FMA rate (PERF.md)
      j["percent_of_peak"] = 100 * gflop / med / (prec == Precision::kBf16 ? 2 * peak.gflops : peak.gflops);
    }
    if (agree)
      j["agreement_with_fp32"] = {{"keypoints_fp32", agree->ref_keypoints}, {"keypoints_bf16", agree->test_keypoints},
                                  {"share_within_1px", agree->share_within_radius},
                                  {"descriptor_cosine_mean", agree->descriptor_cosine_mean},
                                  {"descriptor_cosine_min", agree->descriptor_cosine_min}};
    if (perturbed)
      j["agreement_under_perturbation"] = {{"eps", a->perturb}, {"keypoints_fp32", perturbed->ref_keypoints},
                                           {"keypoints_perturbed", perturbed->test_keypoints},
                                           {"share_within_1px", perturbed->share_within_radius},
                                           {"descriptor_cosine_mean", perturbed->descriptor_cosine_mean},
                                           {"descriptor_cosine_min", perturbed->descriptor_cosine_min}};
    if (a->json) {
      std::printf("%s\n", j.dump().c_str());
    } else {
      std::printf("%s %lldx%lld density %.2f (%s, %s): %.4f s median, %.1f GFLOP dense, %.1f GFLOP/s effective\n",
                  a->model.c_str(), static_cast<long long>(H), static_cast<long long>(W), a->density,
                  j["mode"].get<std::string>().c_str(), precision_name(prec), med, gflop, gflop / med);
      if (a->peak)
        std::printf("  %.1f%% of the %s peak (%.0f GFLOP/s measured now)\n", j["percent_of_peak"].get<double>(),
                    precision_name(prec), j["peak_gflops"].get<double>() * (prec == Precision::kBf16 ? 2 : 1));
      if (agree)
        std::printf("  bf16 vs fp32 on the same input: %.2f%% of %lld keypoints within 1 px, descriptor cosine mean %.6f min %.6f\n",
                    100 * agree->share_within_radius, static_cast<long long>(agree->ref_keypoints),
                    agree->descriptor_cosine_mean, agree->descriptor_cosine_min);
      if (perturbed)
        std::printf("  fp32 vs fp32 on conv weights perturbed by +-%g (relative): %.2f%% of %lld keypoints within 1 px, "
                    "descriptor cosine mean %.6f min %.6f\n", a->perturb, 100 * perturbed->share_within_radius,
                    static_cast<long long>(perturbed->ref_keypoints), perturbed->descriptor_cosine_mean,
                    perturbed->descriptor_cosine_min);
    }
    rc = 0;
  });
}

void add_model_commands(CLI::App& app, int& rc) {
  struct ExportArgs {
    std::string model = "event", weights, onnx;
  };
  auto xa = std::make_shared<ExportArgs>();
  auto* ex = app.add_subcommand("export", "Export a network with its weights to ONNX (opset 13): outputs features, "
                                          "logits and raw descriptors, as our forward");
  ex->add_option("--model", xa->model, "event or superpoint")->check(CLI::IsMember({"event", "superpoint"}))->capture_default_str();
  ex->add_option("--weights", xa->weights, "weights (.safetensors; SuperPoint also .pth)")->required()->check(CLI::ExistingFile);
  ex->add_option("--onnx", xa->onnx, "output .onnx")->required();
  ex->callback([xa, &rc] {
#ifdef EVN_HAVE_ONNX
    if (xa->model == "event") {
      auto net = load_event_branch_weights(xa->weights);
      export_onnx(*net, xa->onnx);
    } else {
      auto net = load_superpoint_weights(xa->weights);
      export_onnx(*net, xa->onnx);
    }
    std::printf("%s -> %s\n", xa->weights.c_str(), xa->onnx.c_str());
    rc = 0;
#else
    fail("export", "built without ONNX support: install libonnx-dev libprotobuf-dev (scripts/setup.sh) and rebuild");
#endif
  });

  struct InitArgs {
    std::string model = "event", out;
    uint64_t seed = 0;
    bool adapter = false;
  };
  auto ia = std::make_shared<InitArgs>();
  auto* in = app.add_subcommand("init-weights", "Write freshly initialised weights (PyTorch's default init, seeded) as "
                                                "safetensors: a starting point for training, or to try the pipeline");
  in->add_option("--model", ia->model, "event or superpoint")->check(CLI::IsMember({"event", "superpoint"}))->capture_default_str();
  in->add_option("--seed", ia->seed, "random seed")->capture_default_str();
  in->add_flag("--latent-adapter", ia->adapter, "event: include the latent adapter (1,477,891 parameters)");
  in->add_option("--out", ia->out, "output .safetensors")->required();
  in->callback([ia, &rc] {
    Rng rng(ia->seed);
    const nlohmann::json recipe = {{"kind", "init"}, {"init", "pytorch-default"}, {"seed", ia->seed},
                                   {"latent_adapter", ia->model == "event" && ia->adapter}};
    const std::map<std::string, std::string> md = nn::weights_metadata(ia->model, recipe);
    if (ia->model == "event") {
      nn::EventBranchOptions o;
      o.latent_adapter = ia->adapter;
      nn::EventBranch net(o, rng);
      net.save(ia->out, md);
      std::printf("event branch, %lld parameters -> %s\n", static_cast<long long>(net.parameter_count()), ia->out.c_str());
    } else {
      nn::SuperPoint net(rng);
      net.save(ia->out, md);
      std::printf("SuperPoint, %lld parameters -> %s\n", static_cast<long long>(net.parameter_count()), ia->out.c_str());
    }
    rc = 0;
  });

  auto ea = std::make_shared<ExtractArgs>();
  auto* e = app.add_subcommand("extract", "Keypoints, scores and descriptors (and dense maps) of an image (SuperPoint) "
                                          "or an event window (event branch) into a safetensors file");
  e->add_option("--model", ea->model, "superpoint or event")->check(CLI::IsMember({"superpoint", "event"}))->capture_default_str();
  e->add_option("--weights", ea->weights,
                "SuperPoint: .pth (e.g. superpoint_v1.pth) or our .safetensors (default: weights/superpoint_evnexus."
                "safetensors); event: .safetensors (required)")
      ->check(CLI::ExistingFile);
  e->add_option("--image", ea->image, "input image (SuperPoint; read as grayscale / 255)")->check(CLI::ExistingFile);
  e->add_option("--events", ea->events, "event file (event branch)")->check(CLI::ExistingFile);
  e->add_option("--t0", ea->t0, "event window start, us (inclusive)");
  e->add_option("--t1", ea->t1, "event window end, us (exclusive); time normalised over the first and last event");
  e->add_option("--top-k", ea->top_k, "keypoints kept (highest scores)")->capture_default_str();
  e->add_flag("--dense", ea->dense, "also write logits [65,H/8,W/8], score_map [H,W], descriptor_map [256,H/8,W/8]");
  e->add_option("--h5", ea->h5, "also add the features to an hloc-style features.h5");
  e->add_option("--threads", ea->threads, "threads (default: all cores)");
  e->add_option("--precision", ea->precision, "convolution precision: fp32 (default) | bf16 (bf16 operands, fp32 accumulation)")
      ->check(CLI::IsMember({"fp32", "bf16"}))->capture_default_str();
  e->add_option("--out", ea->out, "output .safetensors")->required();
  e->add_flag("--timings", ea->timings, "print where the wall time went, phase by phase (stderr)");
  e->callback([ea, &rc] { rc = run_extract(*ea); });

  auto ma = std::make_shared<MatchArgs>();
  auto* m = app.add_subcommand("match", "Mutual-nearest-neighbour matches of two feature files, with a PNG plot");
  m->add_option("a", ma->a, "features of the first image/event window")->required()->check(CLI::ExistingFile);
  m->add_option("b", ma->b, "features of the second")->required()->check(CLI::ExistingFile);
  m->add_option("--ratio", ma->ratio, "Lowe ratio test (0: off)")->capture_default_str();
  m->add_option("--min-similarity", ma->min_sim, "drop matches below this cosine similarity (-2: off)")->capture_default_str();
  m->add_option("--plot", ma->plot, "PNG of the matches over the two pictures (events as latest-polarity images)");
  m->add_option("--out", ma->out, "output .safetensors: matches [M,2] int64 (index in a, index in b), similarity [M]")
      ->required();
  m->callback([ma, &rc] { rc = run_match(*ma); });
}

}  // namespace evn::tools
