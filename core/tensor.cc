#include "core/tensor.h"

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstdlib>
#include <limits>
#include <map>
#include <mutex>
#include <unordered_map>
#include <vector>

#include <malloc.h>
#include <sys/mman.h>
#include <unistd.h>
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

std::atomic<bool> g_heap_on_huge_pages{false};  // set by prefer_huge_pages_for_heap

// Large blocks are cached by exact size and reused: a training step allocates the same
// activation shapes every time, and fresh mmap'd pages cost a page fault per 4 KiB (PERF.md notes
// PyTorch spending 421 s of system time in allocation churn). Small blocks go to malloc.
// Bounded (set_block_cache_bounded, the lean activation memory): the cache never holds memory beyond
// the high-water mark of live large blocks, so it adds no peak RSS. A request no cached block fits
// exactly is served from resident pages wherever the cache has them: by cutting a larger cached
// block to size, else by moving the pages of cached blocks into one new mapping with mremap (no
// copy, no zeroing); only what the cache cannot cover is fresh pages to fault and zero.
// Huge blocks (2 MiB and more) are whole 2 MiB pages at 2 MiB-aligned addresses, and are only ever
// cut or moved at 2 MiB boundaries, so they stay mapped by huge pages (moving a huge page to an
// unaligned place splits it into 512 small ones: a slower step from TLB misses; with the class
// from 8 MiB on, batch 8's 2-8 MiB maps were cut at 4 KiB and lean's step took 13% longer). Smaller requests
// take whole 2 MiB pieces off the end of a huge block when their own class has too little.
// Unbounded (default): every size is kept, no misses in a repeating step.
class BlockCache {
 public:
  static constexpr size_t kMinBytes = size_t{256} << 10;
  static constexpr size_t kHugeBytes = size_t{2} << 20;
  static constexpr size_t kHugeBlock = kHugeBytes;  // blocks from here on are huge-page blocks
  static constexpr size_t kPage = 4096;
  // A block put together by moves is one mapping per piece; pieces are capped so the process's
  // mapping count (vm.max_map_count, 65530 by default) stays far away however long a run goes.
  static constexpr size_t kMaxPieces = 32;
  // At most 8 GiB of the 24 GiB machine; EVN_BLOCK_CACHE_MB overrides (0: no cache, every block
  // goes back to malloc: the smallest footprint, paid in page faults).
  const size_t kMaxCached = [] {
    const char* e = std::getenv("EVN_BLOCK_CACHE_MB");
    return e ? static_cast<size_t>(std::strtoull(e, nullptr, 10)) << 20 : size_t{8} << 30;
  }();
  std::atomic<bool> bounded{false};
  // bytes: a whole number of pages, and of 2 MiB pages from kHugeBlock on (alloc_aligned rounds).
  void* get(size_t bytes) {
    if (bytes < kMinBytes) return std::aligned_alloc(64, bytes);
    std::lock_guard<std::mutex> lock(mu_);
    const int cls = bytes >= kHugeBlock;
    Free& f = free_[cls];
    auto it = f.find(bytes);
    if (it != f.end()) return take(f, it, bytes);
    const bool bnd = bounded.load(std::memory_order_relaxed);
    if (bnd) {
      // The smallest cached block of the class that holds the request, cut to size.
      auto fit = f.lower_bound(bytes);
      // A small request its class cannot cover even by moves takes whole 2 MiB pages from a huge block.
      if (fit == f.end() && !cls && class_bytes(f) < bytes) fit = carve_from_huge(bytes);
      if (fit != f.end()) {
        ++stats_.splits;
        return take(f, fit, bytes);
      }
    }
    ++stats_.misses;
    char* p = map_fresh(bytes);
    if (!p) return nullptr;
    std::vector<size_t> pieces;
    const size_t moved = bnd ? move_cached_into(f, p, bytes, pieces) : 0;
    if (moved) ++stats_.moves;
    if (moved < bytes) pieces.push_back(bytes - moved);
    stats_.fresh_bytes += bytes - moved;
    // Make room under the high-water mark for the fresh part, the other class first (moved pages
    // were resident already: without fresh ones the RSS stays as it was).
    const size_t mark = std::max(stats_.peak_live, live_ + bytes);
    for (int c : {1 - cls, cls})
      while (bnd && moved < bytes && !free_[c].empty() && live_ + cached_ + bytes > mark) {
        auto last = std::prev(free_[c].end());
        munmap(last->second.p, last->first);
        cached_ -= last->first;
        free_[c].erase(last);
      }
    if (pieces.size() > 1) live_pieces_[p] = std::move(pieces);
    note_live(bytes);
    return p;
  }
  void put(void* p, size_t bytes) {
    if (bytes < kMinBytes) return std::free(p);
    std::lock_guard<std::mutex> lock(mu_);
    live_ -= bytes;
    Block b{static_cast<char*>(p), {bytes}};
    if (auto lp = live_pieces_.find(p); lp != live_pieces_.end()) {
      b.pieces = std::move(lp->second);
      live_pieces_.erase(lp);
    }
    if (bytes > kMaxCached) {
      munmap(p, bytes);
      return;
    }
    // Evict the smallest cached blocks first: shapes of the current workload replace old ones.
    for (Free& f : free_)
      while (cached_ + bytes > kMaxCached && !f.empty()) {
        munmap(f.begin()->second.p, f.begin()->first);
        cached_ -= f.begin()->first;
        f.erase(f.begin());
      }
    free_[bytes >= kHugeBlock].emplace(bytes, std::move(b));
    cached_ += bytes;
  }
  TensorMemoryStats stats() {
    std::lock_guard<std::mutex> lock(mu_);
    TensorMemoryStats s = stats_;
    s.live_bytes = live_;
    s.cached_bytes = cached_;
    return s;
  }
  void release() {
    std::lock_guard<std::mutex> lock(mu_);
    for (Free& f : free_) {
      for (auto& [bytes, b] : f) munmap(b.p, bytes);
      f.clear();
    }
    cached_ = 0;
  }
  void reset_peak() {
    std::lock_guard<std::mutex> lock(mu_);
    stats_.peak_live = live_;
    stats_.misses = stats_.splits = stats_.moves = stats_.fresh_bytes = 0;
  }

 private:
  // A cached block: its address and the sizes of the separately mapped pieces it is made of, in
  // address order (one piece unless it was put together by moves).
  struct Block {
    char* p;
    std::vector<size_t> pieces;
  };
  using Free = std::multimap<size_t, Block>;  // by size
  void note_live(size_t bytes) {
    live_ += bytes;
    stats_.peak_live = std::max(stats_.peak_live, live_);
  }
  static size_t class_bytes(const Free& f) {
    size_t n = 0;
    for (const auto& e : f) n += e.first;
    return n;
  }
  // Cut a piece list at `keep` bytes: returns the pieces after it.
  static std::vector<size_t> cut_pieces(std::vector<size_t>& pieces, size_t keep) {
    size_t acc = 0, i = 0;
    for (; acc < keep; ++i) acc += pieces[i];
    std::vector<size_t> rest(pieces.begin() + static_cast<std::ptrdiff_t>(i), pieces.end());
    if (acc > keep) rest.insert(rest.begin(), acc - keep);
    pieces.resize(i);
    if (acc > keep) pieces.back() -= acc - keep;
    return rest;
  }
  // Hand out a cached block, cut to `bytes` if it is larger: the tail stays cached (resident pages
  // for a later request) unless it is too small to reuse.
  void* take(Free& f, Free::iterator it, size_t bytes) {
    const size_t have = it->first;
    Block b = std::move(it->second);
    f.erase(it);
    cached_ -= have;
    if (have > bytes) {
      std::vector<size_t> rest = cut_pieces(b.pieces, bytes);
      const size_t tail = have - bytes;
      if (tail >= kMinBytes) {
        free_[tail >= kHugeBlock].emplace(tail, Block{b.p + bytes, std::move(rest)});
        cached_ += tail;
      } else {
        munmap(b.p + bytes, tail);
      }
    }
    if (b.pieces.size() > 1) live_pieces_[b.p] = std::move(b.pieces);
    note_live(bytes);
    return b.p;
  }
  // For a small request its class cannot hold: whole 2 MiB pages off the end of the largest huge
  // cached block (the huge block keeps its alignment), as a small cached block.
  Free::iterator carve_from_huge(size_t bytes) {
    Free& h = free_[1];
    if (h.empty()) return free_[0].end();
    auto last = std::prev(h.end());
    const size_t have = last->first, want = (bytes + kHugeBytes - 1) / kHugeBytes * kHugeBytes;
    if (have < want) return free_[0].end();
    Block b = std::move(last->second);
    h.erase(last);
    const size_t keep = have - want;
    std::vector<size_t> rest = keep ? cut_pieces(b.pieces, keep) : std::move(b.pieces);
    if (keep) free_[keep >= kHugeBlock].emplace(keep, Block{b.p, std::move(b.pieces)});
    return free_[0].emplace(want, Block{b.p + keep, std::move(rest)});
  }
  // Fresh, untouched pages (no fault or zeroing until written). Sizes from 2 MiB on are
  // 2 MiB-aligned and advised as transparent huge pages: one fault per 2 MiB instead of 512
  // (first-touch faults dominated a one-shot 1024x1024 extraction; below kHugeBlock the size is not
  // rounded, so a tail under 2 MiB stays on small pages). Straight from mmap, so a freed
  // block goes back to the system at once (malloc's heap kept freed mid-size blocks resident).
  char* map_fresh(size_t bytes) {
    if (bytes < kHugeBytes) {
      void* p = mmap(nullptr, bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
      return p == MAP_FAILED ? nullptr : static_cast<char*>(p);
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
  // Move the pages of the class's cached blocks, largest first (fewest pieces), over the front of
  // the fresh mapping p: returns how many bytes were moved and appends the moved pieces. A piece at
  // a time (mremap moves within one mapping); what a block has left goes back to the cache. In the
  // huge class every piece is whole 2 MiB pages, so every move lands aligned.
  size_t move_cached_into(Free& f, char* p, size_t bytes, std::vector<size_t>& pieces) {
    size_t filled = 0;
    while (filled < bytes && !f.empty()) {
      auto last = std::prev(f.end());
      const size_t have = last->first;
      Block b = std::move(last->second);
      f.erase(last);
      cached_ -= have;
      size_t off = 0, i = 0;
      bool failed = false;
      while (i < b.pieces.size() && filled < bytes) {
        if (pieces.size() == kMaxPieces) {
          failed = true;
          break;
        }
        const size_t len = std::min(b.pieces[i], bytes - filled);
        if (mremap(b.p + off, len, len, MREMAP_MAYMOVE | MREMAP_FIXED, p + filled) == MAP_FAILED) {
          failed = true;
          break;
        }
        pieces.push_back(len);
        filled += len;
        off += len;
        if (len < b.pieces[i]) b.pieces[i] -= len;
        else ++i;
      }
      if (off < have) {
        const size_t left = have - off;
        Block rest{b.p + off, std::vector<size_t>(b.pieces.begin() + static_cast<std::ptrdiff_t>(i), b.pieces.end())};
        if (left >= kMinBytes) {
          free_[left >= kHugeBlock].emplace(left, std::move(rest));
          cached_ += left;
        } else {
          munmap(rest.p, left);
        }
      }
      if (failed) break;
    }
    return filled;
  }
  std::mutex mu_;
  Free free_[2];  // [0]: kMinBytes to kHugeBlock, [1]: huge-page blocks
  std::unordered_map<void*, std::vector<size_t>> live_pieces_;  // live blocks of more than one piece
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
  // Large blocks: whole pages, and whole 2 MiB huge pages from 2 MiB on (rounding costs at most half a
  // block, 1 MiB on average: lean's batch-32 peak RSS stayed at 1.31 GB).
  if (bytes >= BlockCache::kHugeBlock) bytes = (bytes + BlockCache::kHugeBytes - 1) / BlockCache::kHugeBytes * BlockCache::kHugeBytes;
  else bytes = bytes >= BlockCache::kMinBytes ? (bytes + 4095) / 4096 * 4096 : (bytes + 63) / 64 * 64;
  if (bytes == 0) bytes = 64;
  // A one-shot process (prefer_huge_pages_for_heap) takes blocks under 2 MiB from its advised
  // heap: huge pages there, where a block of its own would fault in 4 KiB at a time.
  if (bytes < BlockCache::kHugeBytes && g_heap_on_huge_pages.load(std::memory_order_relaxed)) {
    void* p = std::aligned_alloc(64, bytes);
    if (!p) fail("tensor", "out of memory allocating ", bytes, " bytes");
    return std::shared_ptr<T[]>(static_cast<T*>(p), [](T* q) { std::free(q); });
  }
  void* p = block_cache().get(bytes);
  if (!p) fail("tensor", "out of memory allocating ", bytes, " bytes");
  return std::shared_ptr<T[]>(static_cast<T*>(p), [bytes](T* q) { block_cache().put(q, bytes); });
}
}  // namespace

TensorMemoryStats tensor_memory_stats() { return block_cache().stats(); }

namespace {
constexpr size_t kHeapMmapThreshold = size_t{32} << 20;  // glibc's largest M_MMAP_THRESHOLD on 64-bit
// Never trim the heap, serve blocks below kHeapMmapThreshold from it; false where glibc refused.
bool keep_freed_heap() {
  return mallopt(M_TRIM_THRESHOLD, std::numeric_limits<int>::max()) &&
         mallopt(M_MMAP_THRESHOLD, static_cast<int>(kHeapMmapThreshold));
}
}  // namespace

void prefer_huge_pages_for_heap(size_t reserve) {
  static std::once_flag once;
  std::call_once(once, [reserve] {
    if (!keep_freed_heap()) return;  // (a trimmed heap would hand the reserve straight back)
    mallopt(M_TOP_PAD, static_cast<int>(std::min<size_t>(reserve, std::numeric_limits<int>::max())));
    const uintptr_t before = reinterpret_cast<uintptr_t>(sbrk(0));
    void* volatile grow = std::malloc(kHeapMmapThreshold - 4096);  // grows the heap by the block + the top pad (volatile: not elided)
    std::free(grow);
    const uintptr_t after = reinterpret_cast<uintptr_t>(sbrk(0));
    mallopt(M_TOP_PAD, 128 << 10);  // glibc's default again
    const uintptr_t a = (before + BlockCache::kHugeBytes - 1) / BlockCache::kHugeBytes * BlockCache::kHugeBytes;
    const uintptr_t b = after / BlockCache::kHugeBytes * BlockCache::kHugeBytes;
    if (b > a && madvise(reinterpret_cast<void*>(a), b - a, MADV_HUGEPAGE) == 0) g_heap_on_huge_pages = true;
  });
}
void keep_heap_resident() {
  static std::once_flag once;
  std::call_once(once, [] { keep_freed_heap(); });
}
void set_block_cache_bounded(bool on) { block_cache().bounded.store(on, std::memory_order_relaxed); }
void reset_tensor_memory_peak() { block_cache().reset_peak(); }
void release_tensor_memory_cache() { block_cache().release(); }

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
