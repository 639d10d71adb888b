// `evnexus train` killed with SIGKILL at random moments (half of them while a checkpoint is being
// written) and restarted each time ends on weights, optimizer state and log values bit-identical
// to an uninterrupted run; SIGTERM writes a checkpoint and exits 143.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "core/rng.h"
#include "tests/common/train_log.h"
#include "core/safetensors.h"

namespace fs = std::filesystem;
namespace test = evn::test;

namespace {

const char* kConfig = R"({"steps": 60, "batch": 2, "log_every": 1, "checkpoint_every": 1, "validate_every": 10,
  "optimizer": {"warmup_steps": 2}, "data": {"height": 32, "width": 32}, "validation": {"samples": 2}})";

pid_t spawn(const std::string& cfg, const std::string& run) {
  std::fflush(nullptr);  // a child must not inherit (and print again) buffered output
  const pid_t pid = fork();
  if (pid == 0) {
    const std::string log = run + ".stderr";
    freopen(log.c_str(), "a", stderr);
    freopen("/dev/null", "w", stdout);
    execl(EVN_CLI, EVN_CLI, "train", "magicpoint", "--config", cfg.c_str(), "--run", run.c_str(), "--threads", "1",
          "--quiet", static_cast<char*>(nullptr));
    _exit(127);
  }
  return pid;
}

int wait_exit(pid_t pid) {
  int st = 0;
  waitpid(pid, &st, 0);
  return WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
}

bool temp_file_left(const std::string& run) {  // write_file_atomic's ".name.tmp.*" in the run directory
  if (!fs::exists(run)) return false;
  for (const auto& e : fs::directory_iterator(run))
    if (e.path().filename().string().find(".checkpoint.safetensors.tmp.") == 0) return true;
  return false;
}

}  // namespace

TEST(TrainKill, SigkillAtRandomMomentsThenResumeIsBitIdentical) {
  const fs::path dir = fs::temp_directory_path() / ("evn_kill_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string cfg = (dir / "c.json").string(), whole = (dir / "whole").string(), killed = (dir / "killed").string();
  std::ofstream(cfg) << kConfig;
  ASSERT_EQ(wait_exit(spawn(cfg, whole)), 0) << test::file_text(whole + ".stderr");

  // Kill moments follow the run's own progress (log rows, a checkpoint's temp file), not the wall
  // clock, so a loaded machine (slow start-up) cannot turn them all into kills before training.
  evn::Rng rng(2024);
  int kills = 0, during_write = 0, attempts = 0;
  bool finished = false;
  auto rows = [&] {  // log rows written so far
    std::ifstream f(killed + "/log.csv");
    int n = 0;
    std::string l;
    while (std::getline(f, l)) ++n;
    return n;
  };
  while ((kills < 6 || during_write < 1) && attempts < 40 && !finished) {
    ++attempts;
    const int before = rows();
    const pid_t pid = spawn(cfg, killed);
    const bool at_write = attempts % 2 == 0;
    const int extra = 1 + static_cast<int>(rng.below(4));
    const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    bool fire = false;
    while (!fire && std::chrono::steady_clock::now() < give_up) {
      if (waitpid(pid, nullptr, WNOHANG) == pid) {
        finished = true;
        break;
      }
      // Every other kill lands inside a checkpoint write (the temp file exists); the others a
      // random 0-30 ms after a random number of new log rows.
      fire = at_write ? (rows() > before && temp_file_left(killed)) : rows() >= before + extra;
      if (!fire) std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
    if (finished) break;
    if (!at_write) std::this_thread::sleep_for(std::chrono::milliseconds(rng.below(30)));
    kill(pid, SIGKILL);
    wait_exit(pid);
    ++kills;
    during_write += temp_file_left(killed);
  }
  std::printf("%d SIGKILLs, %d of them during a checkpoint write\n", kills, during_write);
  EXPECT_GE(kills, 5) << "the run finished before five kills";
  EXPECT_FALSE(finished) << "the run finished before the kills were done";
  EXPECT_GE(during_write, 1) << "no kill landed during a checkpoint write in " << kills << " kills";
  // SIGTERM: a clean stop with a checkpoint, exit status 128 + 15.
  if (!finished) {
    const int before = rows();
    const pid_t pid = spawn(cfg, killed);
    const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (rows() <= before && std::chrono::steady_clock::now() < give_up && waitpid(pid, nullptr, WNOHANG) != pid)
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    if (kill(pid, 0) == 0) {
      kill(pid, SIGTERM);
      EXPECT_EQ(wait_exit(pid), 143);
    }
  }
  ASSERT_EQ(wait_exit(spawn(cfg, killed)), 0) << test::file_text(killed + ".stderr");
  EXPECT_NE(test::file_text(killed + ".stderr").find("resuming"), std::string::npos);

  const evn::SafeTensors a = evn::SafeTensors::load(whole + "/checkpoint.safetensors"),
                        b = evn::SafeTensors::load(killed + "/checkpoint.safetensors");
  ASSERT_EQ(a.names(), b.names());
  for (const std::string& k : a.names()) EXPECT_EQ(a.entry(k).bytes, b.entry(k).bytes) << k;
  EXPECT_EQ(test::file_text(whole + "/best.safetensors"), test::file_text(killed + "/best.safetensors"));
  EXPECT_EQ(test::log_values(whole + "/log.csv"), test::log_values(killed + "/log.csv"));
  EXPECT_FALSE(temp_file_left(killed)) << "the finished run left a temp file";
  fs::remove_all(dir);
}
