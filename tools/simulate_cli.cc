#include "tools/simulate_cli.h"

#include <cstdio>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <sstream>

#include "core/dist.h"
#include "core/parallel.h"
#include "train/photos.h"
#include "train/simulate.h"

namespace evn::tools {

namespace {

struct SimArgs {
  std::string rig = "davis", out, textures, profile = "handheld";
  int sequences = 1, threads = 0, tasks = 10, task_offset = 2;
  double seconds = 2, frame_scale = 0.5, event_scale = 0.5, fps = 0, contrast = 0.25, noise_rate = 0.05;
  int64_t window_us = 0;
  uint64_t seed = 0;
  bool no_depth = false, oracle = false, paper = false, json = false, quiet = false;
};

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) v.push_back(item);
  return v;
}

int run(const SimArgs& a) {
  set_num_threads(a.threads);
  cv::setNumThreads(num_threads());
  train::SimulateOptions o;
  o.rig = train::rig_from_name(a.rig);
  o.sequences = a.sequences;
  o.seconds = a.seconds;
  o.seed = a.seed;
  o.profile = geometry::motion_profile_from_name(a.profile);
  o.frame_scale = a.frame_scale;
  o.event_scale = a.event_scale;
  o.frame_rate_hz = a.fps;
  o.tasks_per_group = a.tasks;
  o.task_offset_frames = a.task_offset;
  o.event_window_us = a.window_us;
  o.depth = !a.no_depth;
  o.oracle_frames = a.oracle;
  o.esim.contrast_pos = o.esim.contrast_neg = a.contrast;
  o.esim.noise_rate_hz = a.noise_rate;
  o.progress = !a.quiet;
  if (!a.textures.empty()) o.textures = split_list(a.textures);
  if (a.paper) {  // the paper's TUM-VIE benchmark shape: 4 sequences x 200 timestamps over 8 extrinsics
    o.sequences = 4;
    o.tasks_per_group = 100;
    o.seconds = std::max(o.seconds, 10.5);
  }
  const train::SimulateReport r = train::simulate_dataset(o, a.out);
  if (!dist::is_root()) return 0;  // under mpirun rank 0 reports for all
  double ev_s = 0, fr_s = 0;
  int64_t events = 0, frames = 0;
  for (const auto& s : r.sequences) {
    ev_s += s.event_seconds;
    fr_s += s.frame_seconds;
    events += s.events;
    frames += s.frame_seconds > 0 ? s.frames : 0;
  }
  if (a.json) {
    nlohmann::ordered_json j;
    j["out"] = a.out;
    j["rig"] = a.rig;
    j["threads"] = num_threads();
    j["tasks"] = r.tasks;
    j["wall_seconds"] = r.wall_seconds;
    j["events"] = events;
    j["events_per_second"] = ev_s > 0 ? static_cast<double>(events) / ev_s : 0;
    j["frames"] = frames;
    j["frames_per_second"] = fr_s > 0 ? static_cast<double>(frames) / fr_s : 0;
    for (const auto& s : r.sequences)
      j["sequences"].push_back({{"name", s.name}, {"calibration", s.calibration}, {"events", s.events},
                                {"frames", s.frames}, {"event_seconds", s.event_seconds},
                                {"frame_seconds", s.frame_seconds}, {"renders", s.esim.renders},
                                {"rejected", s.esim.rejected}, {"signal_events", s.esim.signal_events},
                                {"noise_events", s.esim.noise_events}, {"hot_events", s.esim.hot_events},
                                {"refractory_dropped", s.esim.refractory_dropped},
                                {"max_change_accepted", s.esim.max_change_accepted}});
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("%-16s %5s %10s %7s %8s %9s %9s %8s %8s\n", "sequence", "calib", "events", "frames", "renders", "Mev/s",
              "frames/s", "ev s", "frame s");
  for (const auto& s : r.sequences)
    std::printf("%-16s %5s %10lld %7d %8lld %9.3f %9.1f %8.1f %8.1f\n", s.name.c_str(), s.calibration.c_str(),
                static_cast<long long>(s.events), s.frames, static_cast<long long>(s.esim.renders),
                s.event_seconds > 0 ? static_cast<double>(s.events) / s.event_seconds * 1e-6 : 0.0,
                s.frame_seconds > 0 ? s.frames / s.frame_seconds : 0.0, s.event_seconds, s.frame_seconds);
  std::printf("wrote %s: %zu sequences, %d tasks (tasks.json, tasks.csv, dataset.json) in %.1f s, %d threads\n",
              a.out.c_str(), r.sequences.size(), r.tasks, r.wall_seconds, num_threads());
  return 0;
}

struct PhotosArgs {
  std::string split = "all";
  bool json = false, cache = false;
};

// The registry as a table (or JSON): what each entry is, where it is read from on this machine.
int run_photos(const PhotosArgs& a) {
  std::vector<const train::PhotoEntry*> rows;
  for (const train::PhotoEntry& e : train::photo_registry())
    if (a.split == "all" || a.split == train::photo_split_name(e.split)) rows.push_back(&e);
  std::map<const train::PhotoEntry*, std::string> file;
  for (const train::PhotoSource& s : train::available_photos({})) file[s.entry] = s.file;
  nlohmann::ordered_json j = nlohmann::ordered_json::array();
  if (!a.json) std::printf("%-46s %-28s %-10s %-10s %-9s %s\n", "id", "package", "kind", "split", "working", "file");
  int present = 0;
  for (const train::PhotoEntry* e : rows) {
    const auto it = file.find(e);
    std::string size = "-";
    if (it != file.end()) {
      ++present;
      if (a.cache) {
        const cv::Mat g = train::load_working_gray({e, e->id, it->second});
        size = std::to_string(g.cols) + "x" + std::to_string(g.rows);
      }
    }
    const std::string f = it == file.end() ? "(missing: install " + e->package + ")" : it->second;
    if (a.json) {
      j.push_back({{"id", e->id}, {"package", e->package}, {"kind", train::photo_kind_name(e->kind)},
                   {"split", train::photo_split_name(e->split)}, {"file", it == file.end() ? "" : it->second},
                   {"available", it != file.end()}});
      if (a.cache && it != file.end()) j.back()["working_size"] = size;
    } else {
      std::printf("%-46s %-28s %-10s %-10s %-9s %s\n", e->id.c_str(), e->package.c_str(), train::photo_kind_name(e->kind),
                  train::photo_split_name(e->split), size.c_str(), f.c_str());
    }
  }
  if (a.json) std::printf("%s\n", j.dump(2).c_str());
  else std::printf("%d of %zu entries present; cache: %s\n", present, rows.size(), train::photo_cache_directory().c_str());
  return 0;
}

}  // namespace

void add_photos_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<PhotosArgs>();
  auto* c = app.add_subcommand("photos", "List the photo registry: every real image used for training and validation, "
                                         "its package, kind, split and file on this machine");
  c->add_option("--split", a->split, "training, validation or all")
      ->check(CLI::IsMember({"training", "validation", "all"}))->capture_default_str();
  c->add_flag("--cache", a->cache, "also derive (or read) each working-size image and show its size");
  c->add_flag("--json", a->json, "print the list as JSON");
  c->callback([a, &rc] { rc = run_photos(*a); });
}

void add_simulate_command(CLI::App& app, int& rc) {
  auto a = std::make_shared<SimArgs>();
  auto* c = app.add_subcommand("simulate",
                               "Simulate a dataset from photograph-textured 3-D rooms: ESIM events, frames, ground-truth "
                               "poses (and depth), in the MVSEC (davis) or TUM-VIE (tumvie) on-disk layout, plus a "
                               "relative-pose task list");
  c->add_option("--rig", a->rig, "davis: one 346x260 sensor for events and frames (MVSEC layout); tumvie: separate "
                                 "frame and event cameras, calibrations A and B (TUM-VIE layout)")
      ->check(CLI::IsMember({"davis", "tumvie"}))->capture_default_str();
  c->add_option("--sequences", a->sequences, "number of sequences (tumvie: each is written once per calibration)")
      ->check(CLI::Range(1, 1000))->capture_default_str();
  c->add_option("--seconds", a->seconds, "duration of each sequence")->check(CLI::Range(0.05, 3600.0))->capture_default_str();
  c->add_option("--seed", a->seed, "random seed: same seed and options, same bytes")->capture_default_str();
  c->add_option("--textures", a->textures,
                "photo registry split 'training' (default), 'validation' or 'all', or a comma-separated list of "
                "registry ids (evnexus photos lists them), opencv-doc file names or image paths");
  c->add_option("--profile", a->profile, "motion: handheld, drone or walking")
      ->check(CLI::IsMember({"handheld", "drone", "walking"}))->capture_default_str();
  c->add_option("--frame-scale", a->frame_scale, "tumvie: frame camera scale of 1024x1024")->capture_default_str();
  c->add_option("--event-scale", a->event_scale, "tumvie: event camera scale of 1280x720")->capture_default_str();
  c->add_option("--fps", a->fps, "frame rate (default: davis 25, tumvie 20)");
  c->add_option("--contrast", a->contrast, "nominal contrast threshold C+ = C- (log intensity)")->capture_default_str();
  c->add_option("--noise-rate", a->noise_rate, "shot-noise events per pixel per second")->capture_default_str();
  c->add_option("--tasks", a->tasks, "relative-pose tasks per sequence and calibration")->capture_default_str();
  c->add_option("--task-offset", a->task_offset, "frame offset t1 - t0 drawn from [0, this] frames")->capture_default_str();
  c->add_option("--window-us", a->window_us, "event window before t0 (default: davis 100000, tumvie 20000)");
  c->add_flag("--no-depth", a->no_depth, "davis: skip the depth maps");
  c->add_flag("--oracle-frames", a->oracle,
              "also render a grey frame from the event camera at each task's t0 (<seq>/oracle/, the task's "
              "oracle_frame_file) for eval --baseline oracle-frame");
  c->add_flag("--paper-benchmark", a->paper, "4 sequences x 100 tasks per calibration (800 tasks), >= 10.5 s each");
  c->add_option("--threads", a->threads, "threads (default: all cores)");
  c->add_flag("--json", a->json, "print the report as one JSON object");
  c->add_flag("--quiet", a->quiet, "no progress bar");
  c->add_option("--out", a->out, "output directory")->required();
  c->callback([a, &rc] { rc = run(*a); });
}

}  // namespace evn::tools
