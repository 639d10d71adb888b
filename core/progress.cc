#include "core/progress.h"

#include <atomic>

#include <unistd.h>

#include <cstdio>

namespace evn {

Progress::Progress(std::string label, int64_t total, std::string unit)
    : label_(std::move(label)), unit_(std::move(unit)), total_(total), tty_(::isatty(2) != 0),
      t0_(std::chrono::steady_clock::now()) {}

namespace {
std::atomic<bool> g_silent{false};
}  // namespace

void Progress::set_silent(bool silent) { g_silent.store(silent); }

void Progress::update(int64_t done, const std::string& note) {
  if (g_silent.load(std::memory_order_relaxed)) return;
  const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  const double rate = el > 0 ? static_cast<double>(done - start_) / el : 0;
  const double eta = rate > 0 ? static_cast<double>(total_ - done) / rate : 0;
  const double frac = total_ > 0 ? static_cast<double>(done) / static_cast<double>(total_) : 1;
  const int decile = static_cast<int>(frac * 10);
  if (!tty_ && decile == last_decile_ && done != total_) return;
  last_decile_ = decile;
  constexpr int kWidth = 28;
  const int fill = static_cast<int>(frac * kWidth);
  std::string bar(static_cast<size_t>(fill), '#');
  bar.resize(kWidth, '.');
  char eta_s[32];  // seconds below a minute, else h:mm:ss
  if (eta < 60) std::snprintf(eta_s, sizeof eta_s, "%.1fs", eta);
  else std::snprintf(eta_s, sizeof eta_s, "%d:%02d:%02d", static_cast<int>(eta / 3600), static_cast<int>(eta / 60) % 60,
                     static_cast<int>(eta) % 60);
  std::fprintf(stderr, "%s%s [%s] %lld/%lld %.2f %s/s ETA %s %s%s", tty_ ? "\r" : "", label_.c_str(),
               bar.c_str(), static_cast<long long>(done), static_cast<long long>(total_), rate, unit_.c_str(),
               eta_s, note.c_str(), tty_ ? "\033[K" : "\n");
  std::fflush(stderr);
}

void Progress::finish(const std::string& note) {
  if (g_silent.load(std::memory_order_relaxed)) return;
  update(total_, note);
  if (tty_) std::fprintf(stderr, "\n");
}

}  // namespace evn
