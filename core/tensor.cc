#include "core/tensor.h"

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstdlib>
#include <map>
#include <mutex>

#include <sys/mman.h>
#include <cstring>
#include <sstream>

namespace evn {

std::string shape_str(const Shape& s) {
  std::ostringstream os;
  os << "[";
  for (size_t i = 0; i < s.size(); ++i) os << (i ? "," : "") << s[i];
  os << "]";
  return os.str();
}

int64_t shape_numel(const Shape& s) {
  int64_t n = 1;
  for (int64_t d : s) {
    if (d < 0) fail("tensor", "negative dimension in shape ", shape_str(s));
    n *= d;
  }
  return n;
}

namespace {

// Large blocks are cached by exact size and reused: a training step allocates the same
// activation shapes every time, and fresh mmap'd pages cost a page fault per 4 KiB (PERF.md notes
// PyTorch spending 421 s of system time in allocation churn). Small blocks go to malloc.
// Bounded (set_block_cache_bounded, the lean activation memory): the cache never holds memory beyond
// the high-water mark of live large blocks; a miss that would push live + cached past it first frees
// cached blocks (largest first), so the cache adds no peak RSS, paid in fresh pages on misses; a
// request a larger cached block can hold is served by cutting that block to size instead. Unbounded (default): every size is kept, no misses in a
// repeating step.
class BlockCache {
 public:
  static constexpr size_t kMinBytes = size_t{256} << 10;
  static constexpr size_t kHugeBytes = size_t{2} << 20;
  static constexpr size_t kPage = 4096;
  // At most 8 GiB of the 24 GiB machine; EVN_BLOCK_CACHE_MB overrides (0: no cache, every block
  // goes back to malloc: the smallest footprint, paid in page faults).
  const size_t kMaxCached = [] {
    const char* e = std::getenv("EVN_BLOCK_CACHE_MB");
    return e ? static_cast<size_t>(std::strtoull(e, nullptr, 10)) << 20 : size_t{8} << 30;
  }();
  std::atomic<bool> bounded{false};
  void* get(size_t bytes) {
    if (bytes >= kMinBytes) {
      std::lock_guard<std::mutex> lock(mu_);
      auto it = free_.find(bytes);
      if (it != free_.end()) {
        void* p = it->second;
        free_.erase(it);
        cached_ -= bytes;
        note_live(bytes);
        return p;
      }
      if (bounded.load(std::memory_order_relaxed)) {
        // The smallest cached block that holds the request, cut to size (its tail goes back to the
        // system): pages already resident instead of fresh ones to fault and zero, and no more
        // memory than before. munmap of the block later covers the rounded-up size it has.
        auto fit = free_.lower_bound(bytes);
        if (fit != free_.end()) {
          char* q = static_cast<char*>(fit->second);
          const size_t have = fit->first, keep = (bytes + kPage - 1) / kPage * kPage;
          free_.erase(fit);
          cached_ -= have;
          if (have > keep) munmap(q + keep, have - keep);
          ++stats_.splits;
          note_live(bytes);
          return q;
        }
      }
      ++stats_.misses;
      // Make room under the high-water mark before taking fresh pages.
      const size_t mark = std::max(stats_.peak_live, live_ + bytes);
      while (bounded.load(std::memory_order_relaxed) && !free_.empty() && live_ + cached_ + bytes > mark) {
        auto last = std::prev(free_.end());
        munmap(last->second, last->first);
        cached_ -= last->first;
        free_.erase(last);
      }
      note_live(bytes);
    }
    if (bytes >= kMinBytes) {
      // Straight from mmap, so a freed block goes back to the system at once (malloc's heap kept
      // freed mid-size blocks resident: RSS above the live peak). 2 MiB-aligned sizes of 8 MiB and
      // more are advised as transparent huge pages: one fault per 2 MiB instead of 512 (first-touch
      // faults dominated a one-shot 1024x1024 extraction).
      if (bytes < 4 * kHugeBytes) {
        void* p = mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
        return p == MAP_FAILED ? nullptr : p;
      }
      // Map 2 MiB more, keep the 2 MiB-aligned part, unmap the ends.
      char* raw = static_cast<char*>(mmap(nullptr, bytes + kHugeBytes, PROT_READ | PROT_WRITE,
                                          MAP_PRIVATE | MAP_ANONYMOUS, -1, 0));
      if (raw == MAP_FAILED) return nullptr;
      const uintptr_t a = reinterpret_cast<uintptr_t>(raw);
      char* p = reinterpret_cast<char*>((a + kHugeBytes - 1) / kHugeBytes * kHugeBytes);
      if (p > raw) munmap(raw, static_cast<size_t>(p - raw));
      const size_t tail = static_cast<size_t>(raw + bytes + kHugeBytes - (p + bytes));
      if (tail) munmap(p + bytes, tail);
      madvise(p, bytes, MADV_HUGEPAGE);
      return p;
    }
    return std::aligned_alloc(64, bytes);
  }
  void put(void* p, size_t bytes) {
    if (bytes >= kMinBytes) {
      std::lock_guard<std::mutex> lock(mu_);
      live_ -= bytes;
      if (bytes <= kMaxCached) {
        // Evict the smallest cached blocks first: shapes of the current workload replace old ones.
        while (cached_ + bytes > kMaxCached && !free_.empty()) {
          munmap(free_.begin()->second, free_.begin()->first);
          cached_ -= free_.begin()->first;
          free_.erase(free_.begin());
        }
        free_.emplace(bytes, p);
        cached_ += bytes;
        return;
      }
      munmap(p, bytes);
      return;
    }
    std::free(p);
  }
  TensorMemoryStats stats() {
    std::lock_guard<std::mutex> lock(mu_);
    TensorMemoryStats s = stats_;
    s.live_bytes = live_;
    s.cached_bytes = cached_;
    return s;
  }
  void reset_peak() {
    std::lock_guard<std::mutex> lock(mu_);
    stats_.peak_live = live_;
    stats_.misses = 0;
    stats_.splits = 0;
  }

 private:
  void note_live(size_t bytes) {
    live_ += bytes;
    stats_.peak_live = std::max(stats_.peak_live, live_);
  }
  std::mutex mu_;
  std::multimap<size_t, void*> free_;
  size_t cached_ = 0, live_ = 0;
  TensorMemoryStats stats_;
};

BlockCache& block_cache() {
  static BlockCache* c = new BlockCache;  // never destroyed: tensors may outlive static teardown
  return *c;
}

template <class T>
std::shared_ptr<T[]> alloc_aligned(int64_t n) {
  size_t bytes = static_cast<size_t>(n) * sizeof(T);
  // Large blocks: whole pages, and whole 2 MiB huge pages from 8 MiB on (rounding costs at most a quarter).
  if (bytes >= 4 * BlockCache::kHugeBytes) bytes = (bytes + BlockCache::kHugeBytes - 1) / BlockCache::kHugeBytes * BlockCache::kHugeBytes;
  else bytes = bytes >= BlockCache::kMinBytes ? (bytes + 4095) / 4096 * 4096 : (bytes + 63) / 64 * 64;
  if (bytes == 0) bytes = 64;
  void* p = block_cache().get(bytes);
  if (!p) fail("tensor", "out of memory allocating ", bytes, " bytes");
  return std::shared_ptr<T[]>(static_cast<T*>(p), [bytes](T* q) { block_cache().put(q, bytes); });
}
}  // namespace

TensorMemoryStats tensor_memory_stats() { return block_cache().stats(); }
void set_block_cache_bounded(bool on) { block_cache().bounded.store(on, std::memory_order_relaxed); }
void reset_tensor_memory_peak() { block_cache().reset_peak(); }

template <class T>
TensorT<T>::TensorT(Shape shape) : shape_(std::move(shape)), numel_(shape_numel(shape_)) {
  storage_ = alloc_aligned<T>(numel_);
  data_ = storage_.get();
  std::memset(static_cast<void*>(data_), 0, static_cast<size_t>(numel_) * sizeof(T));
}

template <class T>
TensorT<T> TensorT<T>::empty(Shape shape) {
  TensorT t;
  t.shape_ = std::move(shape);
  t.numel_ = shape_numel(t.shape_);
  t.storage_ = alloc_aligned<T>(t.numel_);
  t.data_ = t.storage_.get();
  return t;
}

template <class T>
TensorT<T> TensorT<T>::full(Shape shape, T v) {
  TensorT t = empty(std::move(shape));
  t.fill(v);
  return t;
}

template <class T>
TensorT<T> TensorT<T>::from(Shape shape, const std::vector<T>& values) {
  TensorT t = empty(std::move(shape));
  if (static_cast<int64_t>(values.size()) != t.numel_)
    fail("tensor", "from(): shape ", shape_str(t.shape_), " holds ", t.numel_, " values, got ",
         values.size());
  std::copy(values.begin(), values.end(), t.data_);
  return t;
}

template <class T>
int64_t TensorT<T>::dim(int64_t i) const {
  int64_t nd = ndim();
  if (i < 0) i += nd;
  if (i < 0 || i >= nd) fail("tensor", "dim ", i, " out of range for shape ", shape_str(shape_));
  return shape_[static_cast<size_t>(i)];
}

template <class T>
T& TensorT<T>::at(std::initializer_list<int64_t> idx) {
  if (static_cast<int64_t>(idx.size()) != ndim())
    fail("tensor", "at(): ", idx.size(), " indices for shape ", shape_str(shape_));
  int64_t off = 0, k = 0;
  for (int64_t i : idx) {
    if (i < 0 || i >= shape_[static_cast<size_t>(k)])
      fail("tensor", "at(): index ", i, " out of range in dim ", k, " of ", shape_str(shape_));
    off = off * shape_[static_cast<size_t>(k)] + i;
    ++k;
  }
  return data_[off];
}

template <class T>
T TensorT<T>::at(std::initializer_list<int64_t> idx) const {
  return const_cast<TensorT*>(this)->at(idx);
}

template <class T>
TensorT<T> TensorT<T>::slice_batch(int64_t n0, int64_t n1) const {
  if (ndim() < 1 || n0 < 0 || n1 < n0 || n1 > shape_[0])
    fail("tensor", "slice_batch(", n0, ", ", n1, ") out of range for shape ", shape_str(shape_));
  TensorT t = *this;
  int64_t inner = shape_[0] ? numel_ / shape_[0] : 0;
  t.shape_[0] = n1 - n0;
  t.numel_ = inner * (n1 - n0);
  t.data_ = data_ + n0 * inner;
  return t;
}

template <class T>
TensorT<T> TensorT<T>::reshape(Shape shape) const {
  if (shape_numel(shape) != numel_)
    fail("tensor", "reshape ", shape_str(shape_), " -> ", shape_str(shape), " changes numel");
  TensorT t = *this;
  t.shape_ = std::move(shape);
  return t;
}

template <class T>
TensorT<T> TensorT<T>::clone() const {
  TensorT t = empty(shape_);
  if (numel_) std::memcpy(static_cast<void*>(t.data_), data_, static_cast<size_t>(numel_) * sizeof(T));
  return t;
}

template <class T>
void TensorT<T>::fill(T v) {
  for (int64_t i = 0; i < numel_; ++i) data_[i] = v;
}

template <class T>
void TensorT<T>::copy_from(const TensorT& o) {
  if (o.numel_ != numel_)
    fail("tensor", "copy_from ", shape_str(o.shape_), " into ", shape_str(shape_));
  if (numel_) std::memcpy(static_cast<void*>(data_), o.data_, static_cast<size_t>(numel_) * sizeof(T));
}

template class TensorT<float>;
template class TensorT<double>;
template class TensorT<int64_t>;
template class TensorT<int32_t>;
template class TensorT<uint8_t>;
template class TensorT<uint16_t>;  // bfloat16 storage (core/gemm_packed_bf16.h conversions)

}  // namespace evn
