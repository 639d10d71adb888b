#include "events/event_stream.h"

#include <algorithm>

#include "core/error.h"
#include "core/rng.h"

namespace evn::events {

void EventStream::reserve(size_t n) {
  x.reserve(n);
  y.reserve(n);
  t.reserve(n);
  p.reserve(n);
}

void EventStream::append(const EventStream& o) {
  x.insert(x.end(), o.x.begin(), o.x.end());
  y.insert(y.end(), o.y.begin(), o.y.end());
  t.insert(t.end(), o.t.begin(), o.t.end());
  p.insert(p.end(), o.p.begin(), o.p.end());
}

void EventStream::check(const std::string& src) const {
  const size_t n = t.size();
  if (x.size() != n || y.size() != n || p.size() != n)
    fail("events", src, ": arrays differ in length: x ", x.size(), ", y ", y.size(), ", t ", n, ", p ", p.size());
  if (width < 0 || height < 0) fail("events", src, ": invalid geometry ", width, "x", height);
  for (size_t i = 0; i < n; ++i) {
    if (i && t[i] < t[i - 1])
      fail("events", src, ": time goes backwards at event ", i, ": ", t[i], " us after ", t[i - 1], " us");
    if (width && (x[i] >= width || y[i] >= height))
      fail("events", src, ": event ", i, " at (", x[i], ", ", y[i], ") outside the ", width, "x", height, " sensor");
    if (p[i] != 1 && p[i] != -1) fail("events", src, ": event ", i, " has polarity ", int(p[i]), ", expected +1 or -1");
  }
}

size_t EventStream::lower_index(int64_t t0) const {
  return static_cast<size_t>(std::lower_bound(t.begin(), t.end(), t0) - t.begin());
}

EventStream EventStream::slice_index(size_t i0, size_t i1) const {
  i1 = std::min(i1, size());
  i0 = std::min(i0, i1);
  EventStream s;
  s.width = width;
  s.height = height;
  s.x.assign(x.begin() + i0, x.begin() + i1);
  s.y.assign(y.begin() + i0, y.begin() + i1);
  s.t.assign(t.begin() + i0, t.begin() + i1);
  s.p.assign(p.begin() + i0, p.begin() + i1);
  return s;
}

EventStream EventStream::slice_time(int64_t t0, int64_t t1) const {
  return slice_index(lower_index(t0), t1 <= t0 ? lower_index(t0) : lower_index(t1));
}

EventStream uniform_random_events(size_t n, int width, int height, uint64_t seed, int64_t max_dt_us) {
  if (width <= 0 || height <= 0 || width > 65536 || height > 65536 || max_dt_us < 1)
    fail("uniform_random_events", "invalid geometry ", width, "x", height, " or max_dt ", max_dt_us);
  Rng rng(seed);
  EventStream e;
  e.width = width;
  e.height = height;
  e.reserve(n);
  int64_t t = 0;
  for (size_t i = 0; i < n; ++i) {
    t += static_cast<int64_t>(rng.below(static_cast<uint64_t>(max_dt_us)));
    e.push(static_cast<uint16_t>(rng.below(static_cast<uint64_t>(width))),
           static_cast<uint16_t>(rng.below(static_cast<uint64_t>(height))), t, rng.below(2) ? 1 : -1);
  }
  return e;
}

size_t EventStream::count_positive() const {
  return static_cast<size_t>(std::count(p.begin(), p.end(), int8_t{1}));
}

}  // namespace evn::events
