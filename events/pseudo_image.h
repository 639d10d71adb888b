#pragma once
// Event pseudo-images for viewing and for the image-network baseline.
#include <cstdint>
#include <vector>

#include "core/tensor.h"
#include "events/event_stream.h"

namespace evn::events {

// METHOD.md B 2.4, EI-Nexus draw_events_color_image: H x W x 3 BGR uint8, latest polarity wins:
// positive -> (0, 0, 128), negative -> (255, 0, 0), no event -> black.
std::vector<uint8_t> latest_polarity_bgr(const EventStream& ev);
// Per-polarity event counts [2, H, W] (channel 0 negative, 1 positive).
Tensor count_image(const EventStream& ev);
// Time surface [2, H, W]: exp(-(t_ref - t_last) / tau_us) of each pixel's latest event per
// polarity, t_ref = last event time (0 where no event).
Tensor time_surface(const EventStream& ev, double tau_us);

}  // namespace evn::events
