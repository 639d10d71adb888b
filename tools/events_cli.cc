#include "tools/events_cli.h"

#include <algorithm>
#include <cstdio>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "core/error.h"
#include "core/npy.h"
#include "core/progress.h"
#include "events/hdf5_events.h"
#include "events/pseudo_image.h"
#include "events/readers.h"
#include "events/voxel_grid.h"
#include "events/warp.h"
#include "geometry/image_mat.h"
#include "geometry/rectify.h"
#include "tools/eval_data.h"

namespace evn::tools {
namespace {

struct Args {
  std::string file, out, kind = "latest", raw_format = "evt2", calibration, camera = "cam0", x_map, y_map;
  int64_t t0 = INT64_MIN, t1 = INT64_MAX;
  int bins = 16;
  bool json = false, window_time = false;
  double tau_ms = 10;
};

bool ends_with(const std::string& s, const std::string& e) {
  return s.size() >= e.size() && s.compare(s.size() - e.size(), e.size(), e) == 0;
}

int info(const Args& a) {
  events::EventFileInfo fi;
  events::DecodeStats st;
  const events::EventStream e = events::read_event_file(a.file, INT64_MIN, INT64_MAX, &fi, &st);
  const size_t pos = e.count_positive();
  const double span_s = e.empty() ? 0 : static_cast<double>(e.t.back() - e.t.front()) * 1e-6;
  nlohmann::ordered_json j;
  j["file"] = a.file;
  j["format"] = fi.format;
  j["width"] = e.width;
  j["height"] = e.height;
  j["geometry_source"] = fi.geometry_source;
  j["events"] = e.size();
  j["positive"] = pos;
  j["negative"] = e.size() - pos;
  j["t_first_us"] = e.empty() ? 0 : e.t.front();
  j["t_last_us"] = e.empty() ? 0 : e.t.back();
  j["duration_s"] = span_s;
  j["rate_mev_per_s"] = span_s > 0 ? static_cast<double>(e.size()) / span_s * 1e-6 : 0.0;
  j["decode"] = {{"words", st.words},
                 {"time_high", st.time_high},
                 {"skipped_other", st.skipped_other},
                 {"unknown", st.unknown},
                 {"out_of_bounds", st.out_of_bounds},
                 {"time_clamped", st.time_clamped},
                 {"before_time_base", st.before_time_base},
                 {"bad_packets", st.bad_packets}};
  if (st.bad_packets) {
    nlohmann::json bad = nlohmann::json::array();
    for (const auto& [off, why] : st.bad_packet_offsets) bad.push_back({{"offset", off}, {"error", why}});
    j["decode"]["bad_packet_offsets"] = bad;  // the first ones (events of every good packet are kept)
  }
  j["header"] = fi.header;
  if (a.json) {
    std::printf("%s\n", j.dump(2).c_str());
    return 0;
  }
  std::printf("%-16s %s\n", "file", a.file.c_str());
  std::printf("%-16s %s\n", "format", fi.format.c_str());
  std::printf("%-16s %dx%d (%s)\n", "geometry", e.width, e.height, fi.geometry_source.c_str());
  std::printf("%-16s %zu (%zu positive, %zu negative)\n", "events", e.size(), pos, e.size() - pos);
  if (!e.empty())
    std::printf("%-16s %lld .. %lld us (%.6f s)\n", "time", static_cast<long long>(e.t.front()),
                static_cast<long long>(e.t.back()), span_s);
  std::printf("%-16s %.3f Mev/s\n", "rate", j["rate_mev_per_s"].get<double>());
  std::printf("%-16s words %llu, skipped %llu, unknown %llu, out of bounds %llu, clamped %llu\n", "decode",
              static_cast<unsigned long long>(st.words), static_cast<unsigned long long>(st.skipped_other),
              static_cast<unsigned long long>(st.unknown), static_cast<unsigned long long>(st.out_of_bounds),
              static_cast<unsigned long long>(st.time_clamped));
  if (st.bad_packets) {
    std::printf("%-16s %llu skipped (their events lost, every other packet kept), at byte offsets:", "bad packets",
                static_cast<unsigned long long>(st.bad_packets));
    for (const auto& [off, why] : st.bad_packet_offsets) std::printf(" %llu", static_cast<unsigned long long>(off));
    if (st.bad_packets > st.bad_packet_offsets.size()) std::printf(" ...");
    std::printf("\n%-16s %s\n", "first error", st.bad_packet_offsets.front().second.c_str());
  }
  return 0;
}

int convert(const Args& a) {
  const events::EventStream e = events::read_event_file(a.file);
  if (ends_with(a.out, ".npy")) events::write_npy_events(a.out, e);
  else if (ends_with(a.out, ".raw") && a.raw_format == "evt3") events::write_evt3(a.out, e);
  else if (ends_with(a.out, ".raw")) events::write_evt2(a.out, e);
  else if (ends_with(a.out, ".h5") || ends_with(a.out, ".hdf5")) {
    events::Hdf5WriteOptions o;
    o.blosc = events::hdf5_blosc_available();  // like DSEC / TUM-VIE when the plugin is there
    o.gzip_level = o.blosc ? 0 : 4;
    events::write_hdf5_events(a.out, e, o);
  } else {
    fail("events convert", "output ", a.out, ": supported outputs are .npy (structured), .raw (EVT 2.0 or 3.0), .h5 (TUM-VIE layout)");
  }
  std::printf("wrote %zu events to %s\n", e.size(), a.out.c_str());
  return 0;
}

int voxel(const Args& a) {
  const events::EventStream e = events::read_event_file(a.file, a.t0, a.t1);
  events::VoxelGridOptions o;
  o.bins = a.bins;
  if (a.window_time) {
    o.time = events::TimeNormalisation::kWindow;
    o.t0 = a.t0;
    o.t1 = a.t1;
  }
  events::VoxelGridStats st;
  const Tensor g = events::voxel_grid(e, o, &st);
  npy_save(a.out, g);
  std::printf("wrote %s: float32 [%d,%d,%d] from %lld events; active pixels %.2f%%, active 8x8 tiles %.2f%%\n",
              a.out.c_str(), a.bins + 1, e.height, e.width, static_cast<long long>(st.events),
              100 * st.active_pixel_fraction, 100 * st.active_tile_fraction);
  return 0;
}

int render(const Args& a) {
  const events::EventStream e = events::read_event_file(a.file, a.t0, a.t1);
  cv::Mat img;
  if (a.kind == "latest") {
    const auto bgr = events::latest_polarity_bgr(e);
    img = cv::Mat(e.height, e.width, CV_8UC3, const_cast<uint8_t*>(bgr.data())).clone();
  } else if (a.kind == "count" || a.kind == "timesurface") {
    const Tensor t = a.kind == "count" ? events::count_image(e) : events::time_surface(e, a.tau_ms * 1000);
    const int64_t HW = static_cast<int64_t>(e.height) * e.width;
    // Scale by the 99th percentile of the non-zero values: a few hot pixels must not darken the rest.
    std::vector<float> nz;
    for (int64_t i = 0; i < t.numel(); ++i)
      if (t[i] > 0) nz.push_back(t[i]);
    float mx = 1e-12f;
    if (!nz.empty()) {
      const size_t k = std::min(nz.size() - 1, static_cast<size_t>(0.99 * static_cast<double>(nz.size())));
      std::nth_element(nz.begin(), nz.begin() + static_cast<std::ptrdiff_t>(k), nz.end());
      mx = std::max(mx, nz[k]);
    }
    img = cv::Mat(e.height, e.width, CV_8UC3, cv::Scalar(0, 0, 0));
    for (int64_t i = 0; i < HW; ++i) {  // negative -> blue, positive -> red
      auto& px = img.at<cv::Vec3b>(static_cast<int>(i / e.width), static_cast<int>(i % e.width));
      px[0] = static_cast<uint8_t>(std::min(255.f, 255.f * t[i] / mx));
      px[2] = static_cast<uint8_t>(std::min(255.f, 255.f * t[HW + i] / mx));
    }
  } else {
    fail("events render", "--kind must be latest, count or timesurface, got '", a.kind, "'");
  }
  if (std::filesystem::path(a.out).extension() != ".png")
    fail("events render", a.out, ": renders are written as PNG; give --out a .png name");
  geometry::write_png(a.out, img);
  std::printf("wrote %s (%dx%d, %zu events, %s)\n", a.out.c_str(), e.width, e.height, e.size(), a.kind.c_str());
  return 0;
}

// EI-Nexus' MVSEC_rectify.py: every event through the forward maps (MVSEC's text maps, or built
// from the camchain), kept where 0 <= x < W - 1, and every frame remapped through cam0's rectification.
int rectify(const Args& a) {
  events::EventStream e = events::read_event_file(a.file);
  const geometry::KalibrCamera k = read_camera_for(a.calibration, a.camera, e.width, e.height, "events");
  const int W = k.camera.width, H = k.camera.height;
  std::vector<float> mx, my;
  if (a.x_map.empty() != a.y_map.empty()) fail("events rectify", "give both --x-map and --y-map, or neither");
  if (!a.x_map.empty()) {
    mx = geometry::read_map_text(a.x_map, W, H);
    my = geometry::read_map_text(a.y_map, W, H);
  } else {
    geometry::rectify_forward_maps(k, &mx, &my);
  }
  events::WarpStats st;
  const events::WarpedEvents r = events::remap_events(e, mx, my, W, H, &st, 1.0);
  e = {};
  const int64_t m = frame_dims(a.file, "/davis/left/image_raw")[0];
  cv::Mat ix, iy;
  geometry::rectify_inverse_maps(k, W, H, &ix, &iy);
  std::vector<uint8_t> images(static_cast<size_t>(m) * static_cast<size_t>(W) * static_cast<size_t>(H));
  Progress bar("rectify", m, "frames");
  for (int64_t i = 0; i < m; ++i) {
    const cv::Mat raw = load_frame("", a.file + "#davis/left/image_raw", i);
    if (raw.cols != W || raw.rows != H) fail("events rectify", a.file, ": frames are ", raw.cols, "x", raw.rows, ", expected ", W, "x", H);
    cv::Mat out(H, W, CV_8UC1, images.data() + static_cast<size_t>(i) * static_cast<size_t>(W) * static_cast<size_t>(H));
    cv::remap(raw, out, ix, iy, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
    bar.update(i + 1);
  }
  bar.finish();
  events::write_mvsec_rectified(a.out, r, images, static_cast<size_t>(m));
  std::printf("wrote %s: %zu events (%zu dropped outside the rectified image), %lld frames\n", a.out.c_str(), st.kept,
              st.dropped, static_cast<long long>(m));
  return 0;
}

}  // namespace

void add_events_commands(CLI::App& app, int& rc) {
  auto* ev = app.add_subcommand("events", "Event files: info, convert, voxel grid, render, rectify");
  ev->require_subcommand(1);
  auto args = std::make_shared<Args>();
  auto run = [&rc, args](int (*f)(const Args&)) { return [&rc, args, f] { rc = f(*args); }; };

  auto* inf = ev->add_subcommand("info", "Format, geometry, event counts per polarity, time span, rate");
  inf->add_option("file", args->file, "event file (.raw EVT2/EVT3, .dat, .aedat4, .aedat (2.0), .npy, .npz, .txt, DSEC/TUM-VIE/MVSEC .h5)")->required()->check(CLI::ExistingFile);
  inf->add_flag("--json", args->json, "print JSON");
  inf->callback(run(info));

  auto* cv = ev->add_subcommand("convert", "Convert to a format we write: .npy (structured), .raw (EVT 2.0, or 3.0 with --raw-format evt3), .h5 (TUM-VIE layout + ms_to_idx)");
  cv->add_option("in", args->file, "input event file")->required()->check(CLI::ExistingFile);
  cv->add_option("out", args->out, "output .npy, .raw or .h5")->required();
  cv->add_option("--raw-format", args->raw_format, "encoding of a .raw output")->check(CLI::IsMember({"evt2", "evt3"}))
      ->capture_default_str();
  cv->callback(run(convert));

  auto* vx = ev->add_subcommand(
      "voxel",
      "Write the normalised network input for events with t0 <= t < t1 as float32 [bins+1,H,W] .npy "
      "(bins voxel bins, then the binary mask). Time is normalised over the first and last event of the "
      "window (EI-Nexus), or over [t0, t1) with --window-time.");
  vx->add_option("file", args->file, "event file")->required()->check(CLI::ExistingFile);
  vx->add_option("--t0", args->t0, "window start, microseconds (inclusive)")->required();
  vx->add_option("--t1", args->t1, "window end, microseconds (exclusive)")->required();
  vx->add_option("--bins", args->bins, "time bins")->check(CLI::Range(1, 1024));
  vx->add_flag("--window-time", args->window_time, "normalise time over [t0, t1) instead of first/last event");
  vx->add_option("--out", args->out, "output .npy")->required();
  vx->callback(run(voxel));

  auto* rc_ = ev->add_subcommand("rectify", "MVSEC data file -> EI-Nexus' <seq>_rectified.h5 (davis/left/events_rect "
                                            "sub-pixel, image_rect), as its MVSEC_rectify.py");
  rc_->add_option("file", args->file, "MVSEC <seq>_data.hdf5")->required()->check(CLI::ExistingFile);
  rc_->add_option("--calibration", args->calibration, "camchain-imucam-<scene>.yaml (Kalibr)")->required()->check(CLI::ExistingFile);
  rc_->add_option("--camera", args->camera, "camera in the camchain")->capture_default_str();
  rc_->add_option("--x-map", args->x_map, "<scene>_left_x_map.txt (default: maps built from the camchain)")->check(CLI::ExistingFile);
  rc_->add_option("--y-map", args->y_map, "<scene>_left_y_map.txt")->check(CLI::ExistingFile);
  rc_->add_option("--out", args->out, "output <seq>_rectified.h5")->required();
  rc_->callback(run(rectify));

  auto* rd = ev->add_subcommand("render", "Render the events with t0 <= t < t1 as a PNG");
  rd->add_option("file", args->file, "event file")->required()->check(CLI::ExistingFile);
  rd->add_option("--t0", args->t0, "window start, microseconds")->required();
  rd->add_option("--t1", args->t1, "window end, microseconds")->required();
  rd->add_option("--kind", args->kind, "latest (latest polarity, EI-Nexus colours), count, timesurface");
  rd->add_option("--tau-ms", args->tau_ms, "time-surface decay, milliseconds");
  rd->add_option("--out", args->out, "output .png")->required();
  rd->callback(run(render));
}

}  // namespace evn::tools
