#pragma once
// HDF5 event files. Layouts (FORMATS.md):
//   DSEC      /events/{x u16, y u16, t u32 (us, relative), p u8}, /ms_to_idx u64, /t_offset i64
//   TUM-VIE   /events/{x, y u16, t i64 us, p u8}, /ms_to_idx           (also our writer's layout)
//   MVSEC     /davis/left/events f64 [N,4] = (x, y, t seconds, p -1/+1)
// ms_to_idx[k] = first event with t >= k ms (relative time, before t_offset), used to seek.
#include <array>
#include <cstdint>
#include <vector>
#include <memory>
#include <string>

#include "events/event_stream.h"

namespace evn::events {

// The reader (open_hdf5_events) is declared with the other formats' in events/formats.h.
// Seeks with ms_to_idx (or a binary search on t) to the first event with t >= t0, then reads
// while t < t1: only the window's chunks are read.
EventStream read_hdf5_window(const std::string& path, int64_t t0, int64_t t1);
// For each time (us, any order), the index of the first event with t >= it (the event count when
// none): read_hdf5_window's seek for many windows in one pass. Without ms_to_idx (the MVSEC layout)
// a seek is a binary search whose ~20 probes each decode a compressed chunk; this pass decodes each
// chunk up to the last time once. Times going backwards in the file throw, naming the event.
std::vector<int64_t> hdf5_first_events_at_or_after(const std::string& path, const std::vector<int64_t>& t_us);
// The events of each window [t - window_us, t), t in t_end, as index ranges {first, end} for
// read_hdf5_rows: both ends from one hdf5_first_events_at_or_after pass.
std::vector<std::array<int64_t, 2>> hdf5_window_rows(const std::string& path, const std::vector<int64_t>& t_end,
                                                     int64_t window_us);
// Events [begin, end) by index (0 <= begin <= end <= count, else it throws).
EventStream read_hdf5_rows(const std::string& path, int64_t begin, int64_t end);

bool hdf5_blosc_available();  // the Blosc filter plugin (32001) can be loaded

struct Hdf5WriteOptions {
  int gzip_level = 0;  // 0: uncompressed; 1-9: deflate (built into every HDF5)
  bool blosc = false;  // Blosc/ZSTD (filter 32001) like DSEC / TUM-VIE; needs the plugin
  int64_t chunk = 1 << 16;
};
// Writes the TUM-VIE layout plus /ms_to_idx and /width, /height attributes (atomic).
void write_hdf5_events(const std::string& path, const EventStream& ev, const Hdf5WriteOptions& o = {});

// MVSEC-layout files (FORMATS.md): <seq>_data.hdf5 with davis/left/events f64 [N,4] (x, y, t s,
// p -1/+1), davis/left/image_raw u8 [M,H,W] and image_raw_ts f64 [M] (s); <seq>_gt.hdf5 with
// davis/left/pose f64 [K,4,4] (as the caller gives them; the simulator writes T_world_cam, camera to world, MVSEC's
// convention) and pose_ts [K], and depth_image_raw f32 [M,H,W]
// (metres, NaN where unknown, as MVSEC) with depth_image_raw_ts when depth is given. Atomic.
struct MvsecFrames {
  int width = 0, height = 0;
  std::vector<uint8_t> images;            // M * H * W
  std::vector<double> image_ts;           // seconds
  std::vector<float> depth;               // M * H * W, or empty
  std::vector<double> pose_ts;            // seconds
  std::vector<std::array<double, 16>> poses;  // row-major 4x4
};
void write_mvsec_hdf5(const std::string& data_path, const std::string& gt_path, const EventStream& ev,
                      const MvsecFrames& f, int gzip_level = 1);

// EI-Nexus' rectified MVSEC file (its MVSEC_rectify.py writes <scene>/<seq>_rectified.h5):
// davis/left/events_rect f64 [N,4] = (x, y sub-pixel on the rectified image, t s, p -1/+1) and
// davis/left/image_rect u8 [M,H,W]. Atomic.
void write_mvsec_rectified(const std::string& path, const WarpedEvents& ev, const std::vector<uint8_t>& images,
                           size_t frames, int gzip_level = 1);
// The events with t0 <= t < t1 (us) of such an [N,4] float64 dataset (binary search on t, only the
// window read), coordinates kept sub-pixel, on a width x height sensor (rows outside it throw).
WarpedEvents read_mvsec_float_window(const std::string& path, const std::string& dataset, int64_t t0, int64_t t1,
                                     int width, int height);

// A whole dataset read as float64 (any rank), row-major, with its dims; a missing dataset gives an
// empty vector unless `required` (then it throws naming the file and the dataset).
std::vector<double> read_hdf5_f64(const std::string& file, const std::string& dataset, std::vector<uint64_t>* dims = nullptr,
                                  bool required = true);

}  // namespace evn::events
