#include "autograd/profile.h"

#include <atomic>
#include <chrono>
#include <mutex>

namespace evn::ag {

namespace {
std::atomic<bool> g_on{false};
std::mutex g_mu;  // ops are recorded on one thread; the lock only guards against misuse
std::vector<OpProfileRow> g_rows;
int32_t g_next = 0;
double g_last = 0;
}  // namespace

namespace detail {
double profile_now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

int32_t profile_forward(const char* op, const Shape& shape) {
  if (!g_on.load(std::memory_order_relaxed)) return -1;
  const double now = profile_now();
  std::lock_guard<std::mutex> lock(g_mu);
  const int32_t k = g_next++;
  if (static_cast<size_t>(k) >= g_rows.size()) g_rows.push_back(OpProfileRow{op, shape});
  OpProfileRow& r = g_rows[static_cast<size_t>(k)];
  r.forward_s += now - g_last;
  r.calls += 1;
  g_last = now;
  return k;
}

void profile_backward(int32_t row, double seconds) {
  std::lock_guard<std::mutex> lock(g_mu);
  if (row >= 0 && static_cast<size_t>(row) < g_rows.size()) g_rows[static_cast<size_t>(row)].backward_s += seconds;
}
void profile_set_shape(int32_t row, const Shape& shape) {
  std::lock_guard<std::mutex> lock(g_mu);
  if (row >= 0 && static_cast<size_t>(row) < g_rows.size()) g_rows[static_cast<size_t>(row)].shape = shape;
}
}  // namespace detail

void set_op_profiling(bool on) { g_on.store(on); }
bool op_profiling() { return g_on.load(); }

void op_profile_mark() {
  const double now = detail::profile_now();
  std::lock_guard<std::mutex> lock(g_mu);
  g_next = 0;
  g_last = now;
}

void reset_op_profile() {
  std::lock_guard<std::mutex> lock(g_mu);
  g_rows.clear();
  g_next = 0;
}

std::vector<OpProfileRow> op_profile() {
  std::lock_guard<std::mutex> lock(g_mu);
  return g_rows;
}

}  // namespace evn::ag
