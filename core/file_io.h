#pragma once
// Whole-file I/O. Writes are atomic: temp file in the same folder, fsync, rename, fsync folder,
// so a crash mid-save leaves the old file intact.
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

namespace evn {

void write_file_atomic(const std::string& path, const void* data, size_t size);
std::vector<char> read_file(const std::string& path);  // throws "[read_file] path: reason"

// The regular files under the directory root for which keep(path) holds, in at most max_depth
// levels of subdirectories below it (0: root's own files only), sorted as strings. Directory
// links are followed (a data root of linked sequences is a common layout; the depth bound also
// ends a link cycle), and nothing inside a "*.partial" directory (an unfinished simulation) is
// listed. Throws naming the path that cannot be read.
std::vector<std::string> find_files(const std::string& root, int max_depth,
                                    const std::function<bool(const std::filesystem::path&)>& keep);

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
