#include "train/aligned_pairs.h"

#include <algorithm>
#include <filesystem>
#include <memory>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "core/file_io.h"
#include "core/progress.h"
#include "events/aedat4_frames.h"
#include "events/formats.h"
#include "events/readers.h"
#include "events/hdf5_events.h"
#include "train/pose_tasks.h"

namespace evn::train {

namespace fs = std::filesystem;

void AlignedPairOptions::check() const {
  if (window_us <= 0) fail("aligned pairs", "window_us = ", window_us, " must be > 0");
  if (!(laplacian_threshold >= 0)) fail("aligned pairs", "laplacian threshold = ", laplacian_threshold, " must be >= 0");
}

double laplacian_variance(const cv::Mat& gray) {
  if (gray.empty() || gray.type() != CV_8UC1)
    fail("laplacian_variance", "expected a non-empty 8-bit grey frame, got type ", gray.type(), " of ", gray.cols, "x",
         gray.rows);
  cv::Mat lap;
  cv::Laplacian(gray, lap, CV_64F, 1, 1, 0, cv::BORDER_REFLECT_101);
  cv::Scalar mean, sd;
  cv::meanStdDev(lap, mean, sd);
  return sd[0] * sd[0];
}

namespace {
const char* kImages = "/davis/left/image_raw";

bool is_aedat4(const std::string& p) { return p.size() > 7 && p.compare(p.size() - 7, 7, ".aedat4") == 0; }

std::vector<std::string> find_sequences(const std::string& root) {
  auto is_data = [](const fs::path& p) {
    const std::string n = p.filename().string();
    return (n.size() > 10 && n.compare(n.size() - 10, 10, "_data.hdf5") == 0) ||
           (n.size() > 7 && n.compare(n.size() - 7, 7, ".aedat4") == 0 && events::aedat4_has_frames(p.string()));
  };
  if (fs::is_regular_file(root)) {
    if (!is_data(root)) fail("aligned pairs", root, ": neither an MVSEC-layout <seq>_data.hdf5 nor an AEDAT 4.0 file with frames");
    return {root};
  }
  if (!fs::is_directory(root)) fail("aligned pairs", root, ": no such file or directory");
  return find_files(root, 3, is_data);
}
}  // namespace

AlignedPairs::AlignedPairs(const std::vector<std::string>& roots, const AlignedPairOptions& o) : o_(o) {
  o.check();
  if (roots.empty()) fail("aligned pairs", "no data roots given (directories of MVSEC-layout <seq>_data.hdf5 files)");
  std::vector<std::pair<std::string, std::string>> files;  // (file, name relative to its root)
  for (const std::string& r : roots) {
    const std::vector<std::string> f = find_sequences(r);
    if (f.empty())
      fail("aligned pairs", r, ": no <seq>_data.hdf5 (MVSEC layout: davis/left/events, image_raw, image_raw_ts) and "
           "no .aedat4 with a frames stream (COESOT) within three levels; make a corpus with evnexus simulate --rig "
           "davis or scripts/make_pretrain_corpus.sh");
    for (const std::string& p : f)
      files.emplace_back(p, fs::is_directory(r) ? fs::relative(p, r).string() : fs::path(p).filename().string());
  }
  int64_t frames = 0, no_history = 0, blurred = 0;
  int64_t total_frames = 0;
  std::vector<std::array<int64_t, 3>> dims;
  std::vector<std::vector<events::Aedat4FrameInfo>> a4(files.size());  // AEDAT 4.0 sequences' frames
  for (size_t s = 0; s < files.size(); ++s) {
    if (is_aedat4(files[s].first)) {
      a4[s] = events::aedat4_frames(files[s].first);
      if (a4[s].empty()) fail("aligned pairs", files[s].first, ": the frames stream holds no frame");
      dims.push_back({static_cast<int64_t>(a4[s].size()), a4[s][0].height, a4[s][0].width});
      for (const auto& f : a4[s])
        if (f.width != a4[s][0].width || f.height != a4[s][0].height)
          fail("aligned pairs", files[s].first, ": frames change size (", f.width, "x", f.height, " at offset ",
               f.packet_offset, " after ", a4[s][0].width, "x", a4[s][0].height, ")");
    } else {
      dims.push_back(frame_dims(files[s].first, kImages));
    }
    total_frames += dims.back()[0];
  }
  std::unique_ptr<Progress> bar;
  if (o.progress) bar = std::make_unique<Progress>("index aligned pairs", total_frames, "frames");
  nlohmann::ordered_json per = nlohmann::ordered_json::array();
  for (size_t s = 0; s < files.size(); ++s) {
    const std::string& file = files[s].first;
    const bool aedat = !a4[s].empty();
    std::vector<int64_t> ts;
    if (aedat) {
      for (const auto& f : a4[s]) ts.push_back(f.t_us);
    } else {
      for (double v : events::read_hdf5_f64(file, "/davis/left/image_raw_ts")) ts.push_back(std::llround(v * 1e6));
      if (static_cast<int64_t>(ts.size()) != dims[s][0])
        fail("aligned pairs", file, ": ", ts.size(), " image_raw_ts for ", dims[s][0], " frames in ", kImages);
    }
    Sequence q{file, files[s].second, static_cast<int>(dims[s][2]), static_cast<int>(dims[s][1]), a4[s]};
    int64_t t_first = INT64_MAX;
    {
      auto reader = events::open_event_file(file);
      events::EventStream first;
      reader->read(first, 1);
      if (first.size() > 0) t_first = first.t[0];
    }
    // MVSEC layout: every window's event range in one pass over the file, so a sample reads only
    // its own rows (a binary search per window decodes ~20 compressed chunks for ~4 of events).
    const std::vector<std::array<int64_t, 2>> rows =
        aedat ? std::vector<std::array<int64_t, 2>>() : events::hdf5_window_rows(file, ts, o.window_us);
    int64_t kept = 0, hist = 0, blur = 0;
    for (int64_t k = 0; k < dims[s][0]; ++k) {
      if (++frames % 64 == 0 && bar) bar->update(frames);
      const int64_t t = ts[static_cast<size_t>(k)];
      if (t - o.window_us < t_first) {
        ++hist;
        continue;
      }
      if (o.laplacian_filter && laplacian_variance(frame_of(q, k)) < o.laplacian_threshold) {
        ++blur;
        continue;
      }
      index_.push_back({static_cast<int>(seqs_.size()), k, t, aedat ? std::array<int64_t, 2>{} : rows[static_cast<size_t>(k)]});
      ++kept;
    }
    no_history += hist;
    blurred += blur;
    per.push_back({{"sequence", q.name}, {"size", {q.width, q.height}}, {"frames", dims[s][0]}, {"pairs", kept},
                   {"dropped_no_history", hist}, {"dropped_laplacian", blur}});
    min_w_ = seqs_.empty() ? q.width : std::min(min_w_, q.width);
    min_h_ = seqs_.empty() ? q.height : std::min(min_h_, q.height);
    seqs_.push_back(q);
  }
  if (bar) bar->finish();
  if (index_.empty())
    fail("aligned pairs", "no pair left of ", frames, " frames (", no_history, " without ", o.window_us / 1000,
         " ms of events before them, ", blurred, " under the Laplacian-variance threshold ", o.laplacian_threshold, ")");
  const int64_t candidates = frames - no_history;
  summary_ = {{"sequences", seqs_.size()},
              {"frames", frames},
              {"pairs", index_.size()},
              {"dropped_no_history", no_history},
              {"dropped_laplacian", blurred},
              {"laplacian_dropped_fraction", candidates ? static_cast<double>(blurred) / candidates : 0.0},
              {"window_us", o.window_us},
              {"laplacian", {{"enabled", o.laplacian_filter}, {"threshold", o.laplacian_threshold}}},
              {"per_sequence", per}};
}

cv::Mat AlignedPairs::frame_of(const Sequence& s, int64_t k) {
  if (s.aedat4.empty()) return load_frame("", s.file + "#" + kImages, k);
  const std::vector<uint8_t> g = events::aedat4_frame_gray(s.file, s.aedat4[static_cast<size_t>(k)]);
  return cv::Mat(s.height, s.width, CV_8UC1, const_cast<uint8_t*>(g.data())).clone();
}

AlignedPair AlignedPairs::load(size_t i) const {
  if (i >= index_.size()) fail("aligned pairs", "pair ", i, " of ", index_.size());
  const Entry& e = index_[i];
  const Sequence& s = seqs_[static_cast<size_t>(e.sequence)];
  AlignedPair p;
  p.sequence = s.name;
  p.frame_index = e.frame;
  p.t_us = e.t_us;
  p.frame = frame_of(s, e.frame);
  p.events = s.aedat4.empty() ? events::read_hdf5_rows(s.file, e.rows[0], e.rows[1])
                              : events::read_event_file(s.file, e.t_us - o_.window_us, e.t_us);
  p.events.width = s.width;
  p.events.height = s.height;
  for (size_t k = 0; k < p.events.size(); ++k)
    if (p.events.x[k] >= s.width || p.events.y[k] >= s.height)
      fail("aligned pairs", s.file, ": event (", p.events.x[k], ", ", p.events.y[k], ") outside the ", s.width, "x",
           s.height, " frames");
  return p;
}

PairAugmentation sample_pair_augmentation(int width, int height, int crop, bool flips, Rng& rng) {
  if (crop < 1 || crop > width || crop > height)
    fail("augmentation", "crop ", crop, " does not fit a ", width, "x", height, " pair");
  PairAugmentation a;
  a.x0 = static_cast<int>(rng.below(static_cast<uint64_t>(width - crop + 1)));
  a.y0 = static_cast<int>(rng.below(static_cast<uint64_t>(height - crop + 1)));
  if (flips) {
    a.flip_x = rng.uniform() < 0.5;
    a.flip_y = rng.uniform() < 0.5;
  }
  return a;
}

Tensor crop_flip(const Tensor& in, const PairAugmentation& a, int crop) {
  if (in.ndim() != 3 || a.x0 < 0 || a.y0 < 0 || a.x0 + crop > in.shape()[2] || a.y0 + crop > in.shape()[1])
    fail("crop_flip", "input ", shape_str(in.shape()), " cannot hold a ", crop, "x", crop, " crop at (", a.x0, ", ", a.y0, ")");
  const int64_t C = in.shape()[0], H = in.shape()[1], W = in.shape()[2];
  Tensor out({C, crop, crop});
  for (int64_t c = 0; c < C; ++c)
    for (int y = 0; y < crop; ++y) {
      const int64_t sy = a.y0 + (a.flip_y ? crop - 1 - y : y);
      const float* src = in.data() + (c * H + sy) * W + a.x0;
      float* dst = out.data() + (c * crop + y) * crop;
      if (a.flip_x)
        for (int x = 0; x < crop; ++x) dst[x] = src[crop - 1 - x];
      else
        std::copy(src, src + crop, dst);
    }
  return out;
}

}  // namespace evn::train
