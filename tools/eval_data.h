#pragma once
// The benchmarks `evnexus eval` runs, as relative-pose task lists (format
// "evnexus-relative-pose-tasks", the one `evnexus simulate` writes), and the data they point at.
// A task: event window [t0_us - event_window_us, t0_us) of event_file seen by event_camera, the
// frame frame_file[#dataset] / frame_index seen by frame_camera, ground truth R_frame_event,
// t_frame_event (x_frame = R x_event + t).
#include <cstdint>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace evn::tools {

// MVSEC-RPE (METHOD B 4.1) from <root>/<seq>_data.hdf5, <seq>_gt.hdf5, the camchain yaml and the
// pair lists <pairs_dir>/<seq>_final_indices.txt.
nlohmann::json mvsec_rpe_tasks(const std::string& root, const std::vector<std::string>& seqs, const std::string& pairs_dir,
                               int trim0, int trim1, int64_t window);

// TUM-VIE layout (real or simulated): `per_sequence` frames per sequence directory, evenly spread.
nlohmann::json tumvie_tasks(const std::string& root, int per_sequence, int64_t window);

// A frame: a PNG/JPG path relative to root, or "file.hdf5#dataset" with an index into [M, H, W] uint8.
cv::Mat load_frame(const std::string& root, const std::string& spec, int64_t index);

}  // namespace evn::tools
