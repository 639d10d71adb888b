#pragma once
// A one-line progress bar on stderr with rate and ETA; quiet when stderr is not a terminal unless
// forced (then it prints a line every ~10%).
#include <chrono>
#include <cstdint>
#include <string>

namespace evn {

class Progress {
 public:
  Progress(std::string label, int64_t total, std::string unit = "it");
  void update(int64_t done, const std::string& note = "");
  // A resumed job: the rate and ETA count only work done from `done` on.
  void resume_from(int64_t done) {
    start_ = done;
    t0_ = std::chrono::steady_clock::now();
  }
  void finish(const std::string& note = "");
  // Process-wide: no bar draws at all (the ranks other than 0 of an MPI job: one bar per job).
  static void set_silent(bool silent);

 private:
  std::string label_, unit_;
  int64_t total_;
  bool tty_;
  int last_decile_ = -1;
  int64_t start_ = 0;
  std::chrono::steady_clock::time_point t0_;
};

}  // namespace evn
