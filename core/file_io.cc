#include "core/file_io.h"

#include <sys/file.h>

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.h"

namespace evn {

void write_file_atomic(const std::string& path, const void* data, size_t size) {
  namespace fs = std::filesystem;
  const fs::path target(path);
  const fs::path dir = target.has_parent_path() ? target.parent_path() : fs::path(".");
  const std::string tmp = (dir / ("." + target.filename().string() + ".tmp." +
                                  std::to_string(::getpid()))).string();
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) fail("write_file_atomic", path, ": cannot create ", tmp, ": ", std::strerror(errno));
  const char* p = static_cast<const char*>(data);
  size_t left = size;
  while (left > 0) {
    ssize_t w = ::write(fd, p, left);
    if (w < 0) {
      if (errno == EINTR) continue;
      int e = errno;
      ::close(fd);
      ::unlink(tmp.c_str());
      fail("write_file_atomic", path, ": write failed: ", std::strerror(e));
    }
    p += w;
    left -= static_cast<size_t>(w);
  }
  if (::fsync(fd) != 0 || ::close(fd) != 0) {
    int e = errno;
    ::unlink(tmp.c_str());
    fail("write_file_atomic", path, ": fsync/close failed: ", std::strerror(e));
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    int e = errno;
    ::unlink(tmp.c_str());
    fail("write_file_atomic", path, ": rename failed: ", std::strerror(e));
  }
  int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
}

std::vector<char> read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  if (!f) fail("read_file", path, ": cannot open: ", std::strerror(errno));
  const std::streamoff n = f.tellg();
  if (n < 0) fail("read_file", path, ": cannot determine size");
  std::vector<char> buf(static_cast<size_t>(n));
  f.seekg(0);
  if (n > 0 && !f.read(buf.data(), n)) fail("read_file", path, ": short read");
  return buf;
}

std::vector<std::string> find_files(const std::string& root, int max_depth,
                                    const std::function<bool(const std::filesystem::path&)>& keep) {
  namespace fs = std::filesystem;
  if (max_depth < 0) fail("find_files", root, ": max_depth = ", max_depth, " (expected >= 0)");
  std::vector<std::string> out;
  std::error_code ec;
  fs::recursive_directory_iterator it(root, fs::directory_options::follow_directory_symlink, ec), end;
  if (ec) fail("find_files", root, ": cannot list: ", ec.message());
  for (; it != end; it.increment(ec)) {
    if (ec) fail("find_files", root, ": cannot list below it: ", ec.message());
    const fs::path& p = it->path();
    if (p.extension() == ".partial") {
      it.disable_recursion_pending();
      continue;
    }
    if (it.depth() >= max_depth) it.disable_recursion_pending();
    std::error_code fe;
    if (it->is_regular_file(fe) && keep(p)) out.push_back(p.string());  // a dangling link is not a file
  }
  if (ec) fail("find_files", root, ": cannot list below it: ", ec.message());
  std::sort(out.begin(), out.end());
  return out;
}

DirLock::DirLock(const std::string& dir) {
  const std::string p = dir + "/.lock";
  fd_ = ::open(p.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd_ < 0) fail("lock", p, ": cannot open: ", std::strerror(errno));
  if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
    ::close(fd_);
    fd_ = -1;
    fail("lock", dir, " is in use by another process (", p, " is locked): wait for it, or choose another directory");
  }
}

DirLock::~DirLock() {
  if (fd_ >= 0) ::close(fd_);  // closing releases the flock
}

}  // namespace evn
