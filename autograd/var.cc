#include "autograd/var.h"

#include <type_traits>
#include <unordered_set>

#include "autograd/profile.h"
#include "core/gemm_packed_bf16.h"
#include "core/parallel.h"
#include "core/relu_batchnorm.h"

namespace evn::ag {

namespace {
thread_local bool g_grad_enabled = true;
}

bool grad_enabled() { return g_grad_enabled; }
NoGradGuard::NoGradGuard() : prev_(g_grad_enabled) { g_grad_enabled = false; }
NoGradGuard::~NoGradGuard() { g_grad_enabled = prev_; }

Tensor AffineValue::materialize() const {
  Tensor v = Tensor::empty(shape);
  materialize(0, shape[0], v.data());
  return v;
}

void AffineValue::materialize(int64_t n0, int64_t n1, float* out) const {
  if (n0 < 0 || n1 < n0 || n1 > shape[0]) fail("autograd", "AffineValue images [", n0, ", ", n1, ") of ", shape_str(shape));
  const int64_t C = shape[1], HW = shape_numel(shape) / (shape[0] * C);
  if (h.defined()) affine_channels(h.data() + n0 * C * HW, n1 - n0, C, HW, scale.data(), shift.data(), out);
  else affine_channels(f.data() + n0 * C * HW, n1 - n0, C, HW, scale.data(), shift.data(), out);
}

template <class T>
void VarT<T>::materialize() const {
  if constexpr (std::is_same_v<T, float>) node_->value = node_->affine->materialize();
  else fail("autograd", "a compact (affine) value on a non-float node");
}

template <class T>
VarT<T>::VarT(TensorT<T> value, bool requires_grad) : node_(std::make_shared<Node<T>>()) {
  node_->handles = 1;
  node_->value = std::move(value);
  node_->requires_grad = requires_grad;
}

template <class T>
VarT<T> record(const char* op, TensorT<T> value, const std::vector<VarT<T>>& inputs,
               std::function<void(Node<T>&)> backward) {
  auto n = std::make_shared<Node<T>>();
  n->value = std::move(value);
  n->op = op;
  n->is_leaf = false;
  n->profile_row = detail::profile_forward(op, n->value.defined() ? n->value.shape() : Shape{});
  bool any = false;
  if (grad_enabled())
    for (const auto& v : inputs) any = any || v.requires_grad();
  if (any) {
    n->requires_grad = true;
    for (const auto& v : inputs) n->parents.push_back(v.node_ptr());
    n->backward = std::move(backward);
  }
  return VarT<T>(std::move(n));
}

void widen_bf16_grad(Node<float>& n) {
  if (!n.grad16.defined()) return;
  Tensor g = Tensor::empty(n.grad16.shape());
  const uint16_t* h = n.grad16.data();
  float* d = g.data();
  parallel_for(0, g.numel(), 1 << 16, [&](int64_t i0, int64_t i1) {
    for (int64_t i = i0; i < i1; ++i) d[i] = bf16_to_float(h[i]);
  });
  n.grad = std::move(g);
  n.grad16 = TensorT<uint16_t>();
}

template <class T>
void accumulate(Node<T>& parent, const TensorT<T>& g) {
  if (!parent.requires_grad) return;
  widen_bf16_grad(parent);
  if (!parent.grad.defined()) {
    parent.grad = g.clone();
    return;
  }
  if (parent.grad.numel() != g.numel())
    fail("autograd", "gradient of shape ", shape_str(g.shape()), " for a value of shape ",
         shape_str(parent.grad.shape()));
  T* d = parent.grad.data();
  const T* s = g.data();
  for (int64_t i = 0; i < g.numel(); ++i) d[i] += s[i];
}

template <class T>
void VarT<T>::backward() {
  if (!node_) fail("autograd", "backward() on an undefined Var");
  if (node_->value.numel() != 1)
    fail("autograd", "backward() needs a scalar, got shape ", shape_str(node_->value.shape()),
         " from op '", node_->op, "'");
  if (!node_->requires_grad) fail("autograd", "backward() on '", node_->op, "', which does not require grad");
  if (node_->freed) fail("autograd", "backward() through a graph that was already freed (op '", node_->op, "')");
  // Iterative post-order DFS: a node comes after all nodes it feeds.
  // `order` owns the nodes: freeing a node's parent links must not free nodes still to run.
  std::vector<std::shared_ptr<Node<T>>> order;
  std::unordered_set<Node<T>*> seen;
  std::vector<std::pair<std::shared_ptr<Node<T>>, size_t>> stack{{node_, 0}};
  seen.insert(node_.get());
  while (!stack.empty()) {
    auto& [n, i] = stack.back();
    if (i < n->parents.size()) {
      const std::shared_ptr<Node<T>>& p = n->parents[i++];
      if (p->requires_grad && !p->is_leaf && seen.insert(p.get()).second) stack.push_back({p, 0});
    } else {
      order.push_back(n);
      stack.pop_back();
    }
  }
  node_->grad = TensorT<T>::full(node_->value.shape(), T(1));
  for (auto it = order.rbegin(); it != order.rend(); ++it) {
    Node<T>* n = it->get();
    if (n->freed) fail("autograd", "graph through op '", n->op, "' was already freed by an earlier backward()");
    if (n->grad.defined() || n->grad16.defined()) {
      if (!n->backward) fail("autograd", "op '", n->op, "' has no backward");
      if (n->profile_row >= 0) {
        const double t0 = detail::profile_now();
        n->backward(*n);
        detail::profile_backward(n->profile_row, detail::profile_now() - t0);
      } else {
        n->backward(*n);
      }
    }
    // Free what the graph held: closures (and the tensors they captured), links, interim grads.
    n->backward = nullptr;
    n->parents.clear();
    n->grad = TensorT<T>();
    n->grad16 = TensorT<uint16_t>();
    n->freed = true;
  }
}

template class VarT<float>;
template class VarT<double>;
template VarT<float> record<float>(const char*, Tensor, const std::vector<Var>&,
                                   std::function<void(Node<float>&)>);
template VarT<double> record<double>(const char*, TensorD, const std::vector<VarD>&,
                                     std::function<void(Node<double>&)>);
template void accumulate<float>(Node<float>&, const Tensor&);
template void accumulate<double>(Node<double>&, const TensorD&);

}  // namespace evn::ag
