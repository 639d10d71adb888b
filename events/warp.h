#pragma once
// Homography warps of raw event coordinates (METHOD.md A6): x' ~ H x on pixel coordinates (pixel
// centres at integers), sub-pixel results kept as float. Events are kept when the bilinear splat
// has its base pixel on the sensor, 0 <= x' < W and 0 <= y' < H (a hair inside), else dropped.
#include <array>

#include "events/event_stream.h"

namespace evn::events {

struct WarpStats {
  size_t kept = 0, dropped = 0;
};

// H row-major 3x3 (the geometry module's sample_homography); output geometry out_w x out_h.
WarpedEvents warp_events(const EventStream& ev, const std::array<double, 9>& H, int out_w, int out_h,
                         WarpStats* stats = nullptr);

// Rectification maps: event (x, y) goes to (map_x[y*W + x], map_y[y*W + x]) (MVSEC's x/y maps,
// geometry::rectify_forward_maps). Kept when 0 <= x' < out_w - border and likewise y' (NaN dropped);
// EI-Nexus' MVSEC_rectify.py keeps x' < W - 1, i.e. border 1.
WarpedEvents remap_events(const EventStream& ev, const std::vector<float>& map_x, const std::vector<float>& map_y,
                          int out_w, int out_h, WarpStats* stats = nullptr, double border = 1e-4);
// Sub-pixel events back to pixels by truncation (x' >= 0), as numpy indexing with float arrays cast to int does.
EventStream to_pixels(const WarpedEvents& ev);

}  // namespace evn::events
