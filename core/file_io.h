#pragma once
// Whole-file I/O. Writes are atomic: temp file in the same folder, fsync, rename, fsync folder,
// so a crash mid-save leaves the old file intact.
#include <string>
#include <vector>

namespace evn {

void write_file_atomic(const std::string& path, const void* data, size_t size);
std::vector<char> read_file(const std::string& path);  // throws "[read_file] path: reason"

// An exclusive advisory lock (flock) on DIR/.lock for this object's lifetime, so two processes
// never write one run directory; throws naming the directory when another process holds it.
class DirLock {
 public:
  explicit DirLock(const std::string& dir);
  ~DirLock();
  DirLock(const DirLock&) = delete;
  DirLock& operator=(const DirLock&) = delete;

 private:
  int fd_ = -1;
};

}  // namespace evn
