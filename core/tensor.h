#pragma once
// Dense tensor: row-major (NCHW for images), 64-byte aligned storage shared by views.
#include <cstdint>
#include <initializer_list>
#include <memory>
#include <string>
#include <vector>

#include "core/error.h"

namespace evn {

using Shape = std::vector<int64_t>;

std::string shape_str(const Shape& s);        // "[2,17,8,8]"
int64_t shape_numel(const Shape& s);

// Tensor storage of 256 KiB and more (the activations) goes through a block cache; these are its
// counters: bytes handed out now, their high-water mark (since the last reset), bytes cached
// free, and allocations the cache could not serve.
struct TensorMemoryStats {
  size_t live_bytes = 0, peak_live = 0, cached_bytes = 0, misses = 0;
  size_t splits = 0;       // bounded cache: requests served by cutting a larger cached block to size
  size_t moves = 0;        // bounded cache: misses served (in part) by moving cached blocks' pages
  size_t fresh_bytes = 0;  // bytes of fresh pages the misses took (what is faulted in and zeroed)
};
TensorMemoryStats tensor_memory_stats();
void reset_tensor_memory_peak();  // peak_live = live_bytes; misses, splits, moves, fresh_bytes = 0
void release_tensor_memory_cache();  // every cached block back to the system (cached_bytes = 0)
// true: the cache keeps at most the high-water mark of live blocks (no RSS above the live peak; a
// miss is served by moving cached pages where it can, fresh pages for the rest). false (default):
// it keeps every freed size.
void set_block_cache_bounded(bool on);
// For one-shot processes (extract): the malloc heap on transparent huge pages. On this VM a fresh
// 4 KiB page costs ~11 us to fault in, so a 5 MB weights file read, copied and packed three ways
// took 0.1 s of faults; a huge page is one fault per 2 MiB. Grows the main arena's heap by
// `reserve` bytes of address space once (nothing resident until touched), advises it
// MADV_HUGEPAGE and keeps it (no trimming; blocks up to 32 MiB from the heap, not their own
// mappings); tensor storage under 2 MiB then comes from the heap too. Once per process, main
// thread, before the allocations it should serve.
void prefer_huge_pages_for_heap(size_t reserve = size_t{512} << 20);
// For processes that repeat the same work (a training loop): freed heap blocks stay with the
// process (no trimming) and blocks below 32 MiB come from the heap, not their own mappings. The
// tensors below the block cache's 256 KiB (weight-gradient partials, statistics) then reuse
// resident pages: at batch 1 glibc otherwise handed ~165 pages a step back and faulted them in
// again. Once per process, before the work starts; evnexus calls it first thing.
void keep_heap_resident();

template <class T>
class TensorT {
 public:
  TensorT() = default;
  explicit TensorT(Shape shape);                       // zero-filled
  static TensorT empty(Shape shape);                   // uninitialised
  static TensorT zeros(Shape shape) { return TensorT(std::move(shape)); }
  static TensorT full(Shape shape, T v);
  static TensorT from(Shape shape, const std::vector<T>& values);

  const Shape& shape() const { return shape_; }
  int64_t ndim() const { return static_cast<int64_t>(shape_.size()); }
  int64_t dim(int64_t i) const;                        // negative i counts from the end
  int64_t numel() const { return numel_; }
  bool defined() const { return storage_ != nullptr; }

  T* data() { return data_; }
  const T* data() const { return data_; }
  T& operator[](int64_t i) { return data_[i]; }
  const T& operator[](int64_t i) const { return data_[i]; }
  T& at(std::initializer_list<int64_t> idx);           // bounds-checked, for tests and tools
  T at(std::initializer_list<int64_t> idx) const;

  // Views share storage: batch slice [n0, n1) along dim 0, and reshape of the same numel.
  TensorT slice_batch(int64_t n0, int64_t n1) const;
  TensorT reshape(Shape shape) const;
  TensorT clone() const;
  void fill(T v);
  void copy_from(const TensorT& other);                // same numel, any shape
  bool same_shape(const TensorT& o) const { return shape_ == o.shape_; }

  template <class U>
  TensorT<U> cast() const {
    TensorT<U> r = TensorT<U>::empty(shape_);
    for (int64_t i = 0; i < numel_; ++i) r[i] = static_cast<U>(data_[i]);
    return r;
  }

 private:
  Shape shape_;
  int64_t numel_ = 0;
  std::shared_ptr<T[]> storage_;
  T* data_ = nullptr;
};

using Tensor = TensorT<float>;
using TensorD = TensorT<double>;

// Throws "[op] name has shape [..], expected [..]" when shapes differ.
template <class T>
void check_shape(const char* op, const char* name, const TensorT<T>& t, const Shape& expected) {
  if (t.shape() != expected)
    fail(op, name, " has shape ", shape_str(t.shape()), ", expected ", shape_str(expected));
}
template <class T>
void check_ndim(const char* op, const char* name, const TensorT<T>& t, int64_t nd) {
  if (t.ndim() != nd)
    fail(op, name, " must be ", nd, "-d, got shape ", shape_str(t.shape()));
}

}  // namespace evn
