#include "train/target_data.h"

#include <algorithm>
#include <filesystem>
#include <fstream>

#include "core/error.h"
#include "core/file_io.h"
#include "events/formats.h"
#include "events/hdf5_events.h"
#include "events/readers.h"
#include "train/pose_tasks.h"

namespace evn::train {

namespace fs = std::filesystem;

void TargetDataOptions::check() const {
  if (window_us <= 0) fail("target data", "'data.window_us' = ", window_us, " must be > 0");
  if (min_gap < 1 || max_gap < min_gap)
    fail("target data", "frame gap [", min_gap, ", ", max_gap, "] must satisfy 1 <= min_gap <= max_gap (the frame "
         "shown must differ from the slice's)");
}

namespace {

bool ends_with(const std::string& s, const std::string& x) {
  return s.size() >= x.size() && s.compare(s.size() - x.size(), x.size(), x) == 0;
}

std::vector<int64_t> read_timestamps(const fs::path& p) {
  std::ifstream f(p);
  if (!f) fail("target data", p.string(), ": cannot open");
  std::vector<int64_t> ts;
  int line_no = 0;
  for (std::string line; std::getline(f, line);) {
    ++line_no;
    if (line.empty() || line[0] == '#') continue;
    try {
      ts.push_back(std::stoll(line));
    } catch (const std::exception&) {
      fail("target data", p.string(), ":", line_no, ": '", line, "' is not a timestamp (integer microseconds)");
    }
  }
  return ts;
}

}  // namespace

TargetSequences::TargetSequences(const std::vector<std::string>& roots, const TargetDataOptions& o) : o_(o) {
  o.check();
  if (roots.empty()) fail("target data", "no data roots given (--data DIR: a TUM-VIE- or MVSEC-layout dataset)");
  const std::string tum = "-events_left.h5", mv = "_data.hdf5";
  for (const std::string& root : roots) {
    if (!fs::is_directory(root)) fail("target data", root, ": no such directory");
    const std::vector<std::string> files = find_files(root, 3, [&](const fs::path& p) {
      const std::string n = p.filename().string();
      return ends_with(n, tum) || ends_with(n, mv);
    });
    if (files.empty())
      fail("target data", root, ": no <seq>-events_left.h5 (TUM-VIE layout) and no <seq>_data.hdf5 (MVSEC layout) within "
           "three levels; make one with evnexus simulate --rig tumvie");
    for (const std::string& file : files) {
      const fs::path f(file);
      Sequence s;
      s.event_file = f.string();
      s.name = fs::relative(f, root).string();
      const std::string n = f.filename().string();
      if (ends_with(n, tum)) {
        s.layout = "tumvie";
        const std::string seq = n.substr(0, n.size() - tum.size());
        fs::path g;
        for (const fs::path& c : {f.parent_path(), f.parent_path() / (seq + "-vi_gt_data"), fs::path(root) / (seq + "-vi_gt_data")})
          if (fs::exists(c / "image_timestamps_left.txt") && fs::is_directory(c / "left_images")) {
            g = c;
            break;
          }
        if (g.empty())
          fail("target data", s.event_file, ": no left_images/ and image_timestamps_left.txt beside it or in ", seq,
               "-vi_gt_data/");
        s.frame_t = read_timestamps(g / "image_timestamps_left.txt");
        for (const auto& e : fs::directory_iterator(g / "left_images")) {
          const std::string ext = e.path().extension().string();
          if (ext == ".png" || ext == ".jpg" || ext == ".jpeg") s.images.push_back(e.path().string());
        }
        std::sort(s.images.begin(), s.images.end());
        if (s.images.size() != s.frame_t.size())
          fail("target data", g.string(), ": ", s.images.size(), " images in left_images/ for ", s.frame_t.size(),
               " timestamps in image_timestamps_left.txt");
        s.frames = (g / "left_images").string();
        const auto r = events::open_event_file(s.event_file);
        s.ev_w = r->info().width;
        s.ev_h = r->info().height;
        if (s.ev_w <= 0 || s.ev_h <= 0) {  // real TUM-VIE files carry no size: their Gen4 sensors are 1280x720
          s.ev_w = 1280;
          s.ev_h = 720;
        }
      } else {
        s.layout = "mvsec";
        s.frames = s.event_file;
        for (double v : events::read_hdf5_f64(s.event_file, "/davis/left/image_raw_ts"))
          s.frame_t.push_back(static_cast<int64_t>(std::llround(v * 1e6)));
        const auto d = frame_dims(s.event_file, "/davis/left/image_raw");
        if (d[0] != static_cast<int64_t>(s.frame_t.size()))
          fail("target data", s.event_file, ": ", s.frame_t.size(), " image_raw_ts for ", d[0], " frames in image_raw");
        s.ev_w = static_cast<int>(d[2]);  // DAVIS: events and frames share the pixel array
        s.ev_h = static_cast<int>(d[1]);
        s.window = events::hdf5_window_rows(s.event_file, s.frame_t, o.window_us);
      }
      for (size_t k = 1; k < s.frame_t.size(); ++k)
        if (s.frame_t[k] <= s.frame_t[k - 1])
          fail("target data", s.frames, ": frame timestamps not increasing at frame ", k, " (", s.frame_t[k - 1], " then ",
               s.frame_t[k], ")");
      seqs_.push_back(std::move(s));
    }
  }
  min_w_ = min_h_ = INT32_MAX;
  nlohmann::ordered_json per = nlohmann::ordered_json::array();
  for (size_t i = 0; i < seqs_.size(); ++i) {
    const Sequence& s = seqs_[i];
    int64_t t_first = INT64_MAX;
    {
      auto reader = events::open_event_file(s.event_file);
      events::EventStream first;
      reader->read(first, 1);
      if (first.size() > 0) t_first = first.t[0];
    }
    int64_t n = 0;
    const int64_t frames = static_cast<int64_t>(s.frame_t.size());
    if (frames > o.min_gap)  // a slice needs a partner frame at least min_gap away
      for (int64_t k = 0; k < frames; ++k)
        if (s.frame_t[static_cast<size_t>(k)] - o.window_us >= t_first) {
          slices_.push_back({static_cast<int>(i), k});
          ++n;
        }
    min_w_ = std::min(min_w_, s.ev_w);
    min_h_ = std::min(min_h_, s.ev_h);
    per.push_back({{"name", s.name}, {"layout", s.layout}, {"events", std::to_string(s.ev_w) + "x" + std::to_string(s.ev_h)},
                   {"frames", frames}, {"slices", n}});
  }
  if (slices_.empty())
    fail("target data", "no event slice of ", o.window_us, " us before a frame in ", seqs_.size(), " sequence(s) under ",
         roots.front(), ": the recordings are shorter than the window or have fewer than ", o.min_gap + 1, " frames");
  summary_["sequences"] = static_cast<int>(seqs_.size());
  summary_["slices"] = slices_.size();
  summary_["window_us"] = o.window_us;
  summary_["frame_gap"] = {o.min_gap, o.max_gap};
  summary_["per_sequence"] = std::move(per);
}

TargetSample TargetSequences::sample(size_t i, Rng& rng) const {
  if (i >= slices_.size()) fail("target data", "slice ", i, " of ", slices_.size());
  const Slice& sl = slices_[i];
  const int64_t frames = static_cast<int64_t>(seqs_[static_cast<size_t>(sl.sequence)].frame_t.size());
  // Partners at gaps min..max on either side that exist; one is drawn uniformly.
  std::vector<int64_t> cand;
  for (int64_t g = o_.min_gap; g <= o_.max_gap; ++g)
    for (int64_t j : {sl.frame - g, sl.frame + g})
      if (j >= 0 && j < frames) cand.push_back(j);
  if (cand.empty())  // shorter sequences than max_gap on both sides: the nearest frame at least min_gap away
    cand.push_back(sl.frame + o_.min_gap < frames ? sl.frame + o_.min_gap : std::max<int64_t>(0, sl.frame - o_.min_gap));
  TargetSample s;
  s.sequence = sl.sequence;
  s.event_frame = sl.frame;
  s.frame = cand[rng.below(cand.size())];
  return s;
}

events::EventStream TargetSequences::events(const TargetSample& s) const {
  const Sequence& q = seqs_.at(static_cast<size_t>(s.sequence));
  const int64_t t = q.frame_t.at(static_cast<size_t>(s.event_frame));
  const size_t f = static_cast<size_t>(s.event_frame);
  events::EventStream ev = q.window.empty() ? events::read_hdf5_window(q.event_file, t - o_.window_us, t)
                                            : events::read_hdf5_rows(q.event_file, q.window[f][0], q.window[f][1]);
  ev.width = q.ev_w;
  ev.height = q.ev_h;
  for (size_t k = 0; k < ev.size(); ++k)
    if (ev.x[k] >= q.ev_w || ev.y[k] >= q.ev_h)
      fail("target data", q.event_file, ": event (", ev.x[k], ", ", ev.y[k], ") outside the ", q.ev_w, "x", q.ev_h, " sensor");
  return ev;
}

cv::Mat TargetSequences::frame(int sequence, int64_t j) const {
  const Sequence& q = seqs_.at(static_cast<size_t>(sequence));
  if (j < 0 || j >= static_cast<int64_t>(q.frame_t.size()))
    fail("target data", q.frames, ": frame ", j, " of ", q.frame_t.size());
  if (q.layout == "mvsec") return load_frame("", q.frames + "#/davis/left/image_raw", j);
  return load_frame("", q.images[static_cast<size_t>(j)], 0);
}

}  // namespace evn::train
