#pragma once
// The network's event input (METHOD.md A3, B 2.1): a voxel grid of `bins` time bins plus the binary
// event mask, [bins + 1, H, W] float32. Trilinear splat (bilinear in x, y for float coordinates,
// linear in time), polarity +1 / -1, then (v - mean) / std over the non-zero voxels (std unbiased;
// std 0: mean only). Mask = pixel has >= 1 event (no uint8 truncation, unlike EI-Nexus).
// Built in O(N) from the events, in parallel row bands with a fixed event order per band, so the
// result repeats bit for bit at any thread count.
#include <cstdint>
#include <vector>

#include "core/tensor.h"
#include "events/event_stream.h"

namespace evn::events {

enum class TimeNormalisation {
  kFirstLastEvent,  // t_norm = (bins - 1)(t - t_first) / (t_last - t_first)  (EI-Nexus)
  kWindow,          // t_norm = (bins - 1)(t - t0) / (t1 - t0) over the requested [t0, t1)
};

struct VoxelGridOptions {
  int bins = 16;
  TimeNormalisation time = TimeNormalisation::kFirstLastEvent;
  int64_t t0 = 0, t1 = 0;  // the window, for kWindow
  bool normalise = true;
  bool mask_channel = true;  // append the binary mask as channel `bins`
  int tile = 8;              // tile size for the active-tile list (the network's 1/8 grid)
  void check() const;
};

struct VoxelGridStats {
  int64_t events = 0;
  int64_t active_pixels = 0;
  std::vector<int32_t> active_tiles;  // tile indices ty * tiles_x + tx, increasing
  int tiles_x = 0, tiles_y = 0;
  double active_pixel_fraction = 0, active_tile_fraction = 0;
  double mean = 0, stddev = 0;        // of the non-zero voxels before normalisation
};

// Output [bins (+1), height, width]; events outside the geometry throw.
Tensor voxel_grid(const EventStream& ev, const VoxelGridOptions& o, VoxelGridStats* stats = nullptr);
Tensor voxel_grid(const WarpedEvents& ev, const VoxelGridOptions& o, VoxelGridStats* stats = nullptr);

// The obvious serial loops, for tests (same conventions, double accumulation).
Tensor voxel_grid_reference(const WarpedEvents& ev, const VoxelGridOptions& o);
WarpedEvents to_float(const EventStream& ev);

}  // namespace evn::events
