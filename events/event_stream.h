#pragma once
// Events as a structure of arrays: pixel x, y (uint16; origin top-left), t in microseconds (int64,
// non-decreasing), p in {+1, -1}. width/height = sensor geometry (0 = unknown).
#include <cstdint>
#include <string>
#include <vector>

namespace evn::events {

struct EventStream {
  int width = 0, height = 0;
  std::vector<uint16_t> x, y;
  std::vector<int64_t> t;
  std::vector<int8_t> p;

  size_t size() const { return t.size(); }
  bool empty() const { return t.empty(); }
  void reserve(size_t n);
  void push(uint16_t ex, uint16_t ey, int64_t et, int8_t ep) {
    x.push_back(ex);
    y.push_back(ey);
    t.push_back(et);
    p.push_back(ep);
  }
  void append(const EventStream& o);
  // Throws naming `source`, the index and the value: unequal arrays, time going backwards,
  // coordinates outside the geometry (when known), polarity not +-1.
  void check(const std::string& source) const;
  size_t lower_index(int64_t t0) const;                 // first event with t >= t0 (binary search)
  EventStream slice_time(int64_t t0, int64_t t1) const;  // events with t0 <= t < t1
  EventStream slice_index(size_t i0, size_t i1) const;
  size_t count_positive() const;
};

// Uniform random events (pixels uniform on the sensor, polarity fair, time steps uniform in
// [0, max_dt_us) so t is non-decreasing), seeded: for tests and benchmarks.
EventStream uniform_random_events(size_t n, int width, int height, uint64_t seed, int64_t max_dt_us = 3);

// Events with sub-pixel float coordinates (after a homography or rectification), same conventions.
struct WarpedEvents {
  int width = 0, height = 0;
  std::vector<float> x, y;
  std::vector<int64_t> t;
  std::vector<int8_t> p;
  size_t size() const { return t.size(); }
};

}  // namespace evn::events
