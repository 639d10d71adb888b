#pragma once
// Minimal reverse-mode autograd. A Var holds a value and, after backward(), a gradient. Ops record
// a backward closure that keeps only what it needs; backward() runs them in reverse topological
// order, accumulates into leaves and frees the graph. An op recorded without a backward throws
// (naming the op) when a gradient reaches it.
// Memory: an intermediate value lives only while a Var refers to it. When the last Var handle of
// a non-leaf node that is part of a graph goes away, its value is released: backward closures
// keep what they need (tensors share storage), so the graph never pins activations nobody uses
// (a conv output consumed by ReLU, a BN output consumed by max-pool).
#include <atomic>
#include <functional>
#include <memory>
#include <vector>

#include "core/tensor.h"

namespace evn::ag {

// A float value kept in a compact form: value[n, c, ...] = fma(r[n, c, ...], scale[c], shift[c]), r
// in fp32 (f) or as bf16 bits (h); a fused VGG block's BatchNorm output, whose r its backward keeps
// anyway. A node may hold only this: ops that understand it read r directly, value() recomputes the
// tensor on first use (the forward's own bits: core/relu_batchnorm.h affine_channels).
struct AffineValue {
  Shape shape;                 // [N, C, H, W]
  Tensor f;                    // r in fp32, or
  TensorT<uint16_t> h;         // r as bf16 bits
  Tensor scale, shift;         // [C]
  Tensor materialize() const;  // the whole value
  void materialize(int64_t n0, int64_t n1, float* out) const;  // images [n0, n1) into out
};

template <class T>
struct Node {
  TensorT<T> value;
  std::shared_ptr<const AffineValue> affine;  // float only: value may be left undefined until read
  TensorT<T> grad;            // undefined until a gradient arrives
  // float only: a gradient held as bf16 bits instead (grad then undefined). Only nodes whose
  // backward reads it set bf16_grad_ok (a lean fused block), and only a bf16 grad-input kernel
  // writes it, as the first gradient to arrive; a second one widens it into grad first.
  TensorT<uint16_t> grad16;
  bool bf16_grad_ok = false;
  bool requires_grad = false;
  bool is_leaf = true;
  bool freed = false;         // set once backward has consumed this node's closure
  const char* op = "leaf";
  int32_t profile_row = -1;   // autograd/profile.h, when profiling
  std::atomic<int32_t> handles{0};  // Var objects referring to this node (not graph links)
  std::vector<std::shared_ptr<Node>> parents;
  std::function<void(Node&)> backward;  // reads this->grad, accumulates into parents
};

template <class T>
class VarT {
 public:
  VarT() = default;
  explicit VarT(TensorT<T> value, bool requires_grad = false);
  explicit VarT(std::shared_ptr<Node<T>> n) : node_(std::move(n)) { acquire(); }
  VarT(const VarT& o) : node_(o.node_) { acquire(); }
  VarT(VarT&& o) noexcept : node_(std::move(o.node_)) {}  // the handle moves with the pointer
  VarT& operator=(const VarT& o) {
    if (this != &o) {
      auto keep = o.node_;  // o may be owned by what release() frees
      release();
      node_ = std::move(keep);
      acquire();
    }
    return *this;
  }
  VarT& operator=(VarT&& o) noexcept {
    if (this != &o) {
      release();
      node_ = std::move(o.node_);
    }
    return *this;
  }
  ~VarT() { release(); }

  bool defined() const { return node_ != nullptr; }
  const TensorT<T>& value() const {
    if (node_->affine && !node_->value.defined()) materialize();
    return node_->value;
  }
  TensorT<T>& value() {
    if (node_->affine && !node_->value.defined()) materialize();
    return node_->value;
  }
  const Shape& shape() const {
    return node_->value.defined() || !node_->affine ? node_->value.shape() : node_->affine->shape;
  }
  // The compact form, when this value has one (it may then never have been materialized).
  const AffineValue* affine() const { return node_ ? node_->affine.get() : nullptr; }
  const TensorT<T>& grad() const { return node_->grad; }
  TensorT<T>& grad() { return node_->grad; }
  bool requires_grad() const { return node_ && node_->requires_grad; }
  const char* op() const { return node_->op; }
  void zero_grad() { node_->grad = TensorT<T>(); }
  // Backpropagates from this scalar (numel 1); frees the graph behind it.
  void backward();
  Node<T>* node() const { return node_.get(); }
  const std::shared_ptr<Node<T>>& node_ptr() const { return node_; }

 private:
  void acquire() {
    if (node_) node_->handles.fetch_add(1, std::memory_order_relaxed);
  }
  void release() {
    if (!node_) return;
    if (node_->handles.fetch_sub(1, std::memory_order_acq_rel) == 1 && !node_->is_leaf && node_->requires_grad) {
      node_->value = TensorT<T>();
      node_->affine.reset();  // closures that need r keep their own reference
    }
    node_.reset();
  }
  void materialize() const;
  std::shared_ptr<Node<T>> node_;
};

using Var = VarT<float>;
using VarD = VarT<double>;

bool grad_enabled();
// Disables recording for its scope (inference, EMA updates, evaluation).
class NoGradGuard {
 public:
  NoGradGuard();
  ~NoGradGuard();
  NoGradGuard(const NoGradGuard&) = delete;
  NoGradGuard& operator=(const NoGradGuard&) = delete;

 private:
  bool prev_;
};

// Records an op. When recording is off or no input requires grad, the result is a constant.
// backward may be empty: then reaching this node in backward() throws "[autograd] op '<op>'...".
template <class T>
VarT<T> record(const char* op, TensorT<T> value, const std::vector<VarT<T>>& inputs,
               std::function<void(Node<T>&)> backward);

// A bf16 gradient (Node::grad16) widened into grad, exactly, before anything adds to it.
void widen_bf16_grad(Node<float>& n);
inline void widen_bf16_grad(Node<double>&) {}
// parent.grad += g (allocating on first use). Skips parents that do not require grad.
template <class T>
void accumulate(Node<T>& parent, const TensorT<T>& g);
// Takes ownership of a freshly computed g (no copy on first use); g must not be shared.
template <class T>
void accumulate(Node<T>& parent, TensorT<T>&& g) {
  widen_bf16_grad(parent);
  if (parent.requires_grad && !parent.grad.defined()) parent.grad = std::move(g);
  else accumulate(parent, static_cast<const TensorT<T>&>(g));
}
// As accumulate, but lets `compute(out)` overwrite a buffer of `shape` (no copy on first use).
template <class T, class F>
void accumulate_with(Node<T>& parent, const Shape& shape, F&& compute) {
  if (!parent.requires_grad) return;
  widen_bf16_grad(parent);
  if (!parent.grad.defined()) {
    TensorT<T> g = TensorT<T>::empty(shape);
    compute(g);
    parent.grad = std::move(g);
  } else {
    TensorT<T> g = TensorT<T>::empty(shape);
    compute(g);
    accumulate(parent, static_cast<const TensorT<T>&>(g));
  }
}

}  // namespace evn::ag
