#include "autograd/ops.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <type_traits>

#include "autograd/profile.h"
#include "core/activation.h"
#include "core/bilinear.h"
#include "core/depth_to_space.h"
#include "core/detail/lane_sum.h"
#include "core/gemm.h"
#include "core/gemm_packed_bf16.h"
#include "core/parallel.h"
#include "core/normalize.h"
#include "core/pool.h"
#include "core/relu_batchnorm.h"
#include "core/softmax.h"

namespace evn::ag {

// ---------------------------------------------------------------- convolution, activations
template <class T>
VarT<T> conv2d(const VarT<T>& x, const VarT<T>& w, const VarT<T>& b, const Conv2dParams& p, Precision prec) {
  const TensorT<T>* bias = b.defined() ? &b.value() : nullptr;
  conv2d_shape("conv2d", x.value(), w.value(), p);  // checks ranks before the shape is derived
  TensorT<T> y = TensorT<T>::empty(conv2d_output_shape(x.shape(), w.shape(), p));
  conv2d_forward(x.value(), w.value(), bias, p, y, prec);
  std::vector<VarT<T>> in{x, w};
  if (b.defined()) in.push_back(b);
  const bool has_b = b.defined();
  // An input in compact form (a fused block's output) is saved as that, and recomputed for grad-weight.
  std::shared_ptr<const AffineValue> xa = x.node()->affine;
  TensorT<T> xv = xa ? TensorT<T>() : x.value(), wv = w.value();
  const Shape xs = x.shape();
  return record<T>("conv2d", std::move(y), in, [xa, xv, xs, wv, p, has_b, prec](Node<T>& n) {
    Node<T>& nx = *n.parents[0];
    Node<T>& nw = *n.parents[1];
    if (nx.requires_grad)
      accumulate_with(nx, xs, [&](TensorT<T>& g) { conv2d_backward_input(n.grad, wv, p, g, prec); });
    Node<T>* nb = has_b ? n.parents[2].get() : nullptr;
    const bool need_b = nb && nb->requires_grad;
    if (nw.requires_grad || need_b) {
      TensorT<T> dw = TensorT<T>::empty(wv.shape());
      TensorT<T> db = TensorT<T>::empty({wv.dim(0)});
      TensorT<T> xin = xv;
      if constexpr (std::is_same_v<T, float>)
        if (xa) xin = xa->materialize();
      conv2d_backward_weight(xin, n.grad, p, dw, need_b ? &db : nullptr, prec);
      accumulate(nw, std::move(dw));
      if (need_b) accumulate(*nb, std::move(db));
    }
  });
}

template <class T>
VarT<T> relu(const VarT<T>& x) {
  TensorT<T> y = TensorT<T>::empty(x.shape());
  relu_forward(x.value(), y);
  TensorT<T> yv = y;  // the output carries the mask: all the backward keeps
  return record<T>("relu", std::move(y), {x}, [yv](Node<T>& n) {
    accumulate_with(*n.parents[0], yv.shape(), [&](TensorT<T>& g) { relu_backward(yv, n.grad, g); });
  });
}

namespace {
// The fast path (and double, for gradchecks): x and r saved as they are. With pool, the block's
// 2x2 max-pool comes out of BatchNorm's last pass (the full-resolution output is never stored) and
// the backward takes the pooled gradient and the argmax straight into BatchNorm's backward.
template <class T>
VarT<T> conv_relu_bn_train_exact(const VarT<T>& x, const VarT<T>& w, const VarT<T>& b, const VarT<T>& gamma,
                           const VarT<T>& beta, TensorT<T>* running_mean, TensorT<T>* running_var,
                           const Conv2dParams& p, const BatchNormParams& bp, Precision prec, bool pool) {
  const char* op = pool ? "conv_relu_bn_pool_train" : "conv_relu_bn_train";
  conv2d_shape(op, x.value(), w.value(), p);
  const bool has_b = b.defined();
  const Shape rs = conv2d_output_shape(x.shape(), w.shape(), p);
  if (pool && (rs[2] < 2 || rs[3] < 2)) fail(op, "output ", shape_str(rs), " is smaller than 2x2");
  const int64_t C = rs[1];
  const Shape ps{rs[0], C, rs[2] / 2, rs[3] / 2};
  TensorT<T> y = pool ? TensorT<T>::empty(ps) : TensorT<T>::empty(rs), mean = TensorT<T>::empty({C}),
             invstd = TensorT<T>::empty({C});
  TensorT<uint8_t> am = pool ? TensorT<uint8_t>::empty(ps) : TensorT<uint8_t>();
  bool half = false;
  if constexpr (std::is_same_v<T, float>) half = effective_precision(prec) == Precision::kBf16;
  TensorT<uint16_t> rh = half ? TensorT<uint16_t>::empty(rs) : TensorT<uint16_t>();
  TensorT<T> r;
  bool from_epilogue = false;
  if constexpr (std::is_same_v<T, float>) {
    if (half && conv2d_bf16_direct(x.shape(), w.shape(), p)) {
      // bf16 3x3: r's bits and BatchNorm's sums come out of the convolution's epilogue (no fp32 r,
      // no statistics pass), and y is the BN of those bits, as the lean block computes it.
      std::vector<double> sums;
      conv2d_forward_bf16_stats(Bf16Source(x.value().data()), x.shape(), w.value(), has_b ? &b.value() : nullptr, rh,
                                sums, /*relu=*/true);
      Tensor scale = Tensor::empty({C}), shift = Tensor::empty({C});
      batchnorm2d_train_stats(sums.data(), rs[0] * rs[2] * rs[3], gamma.value(), beta.value(), bp, mean, invstd,
                              running_mean, running_var, scale, shift);
      const int64_t HW = rs[2] * rs[3];
      if (!pool) {
        affine_channels(rh.data(), rs[0], C, HW, scale.data(), shift.data(), y.data());
      } else {
        affine_maxpool2x2(rh.data(), rs[0], C, rs[2], rs[3], scale.data(), shift.data(), y.data(), am.data());
      }
      from_epilogue = true;
    }
  }
  if (!from_epilogue) {
    r = TensorT<T>::empty(rs);
    conv2d_forward(x.value(), w.value(), has_b ? &b.value() : nullptr, p, r, prec, /*relu=*/true);
    TensorT<T> no_y;
    batchnorm2d_train_forward(r, gamma.value(), beta.value(), bp, pool ? no_y : y, mean, invstd, running_mean,
                              running_var, half ? &rh : nullptr, static_cast<TensorT<T>*>(nullptr),
                              static_cast<TensorT<T>*>(nullptr), pool ? &y : nullptr, pool ? &am : nullptr);
    if (half) r = TensorT<T>();  // the bf16 copy is what backward reads
  }
  std::vector<VarT<T>> in{x, w, gamma, beta};
  if (has_b) in.push_back(b);
  TensorT<T> xv = x.value(), wv = w.value(), gv = gamma.value();
  return record<T>(op, std::move(y), in,
                   [xv, wv, gv, r, rh, am, rs, mean, invstd, p, prec, has_b, half, pool](Node<T>& n) mutable {
    Node<T>& nx = *n.parents[0];
    Node<T>& nw = *n.parents[1];
    Node<T>* nb = has_b ? n.parents[4].get() : nullptr;
    const int64_t C = gv.numel();
    TensorT<T> dg = TensorT<T>::empty({C}), dbeta = TensorT<T>::empty({C}), db = TensorT<T>::empty({C});
    // bf16 3x3: dz is written as bf16 bits, which both direct kernels read as they lie (each
    // rounded fp32 dz to the same bits while packing): half the traffic, the same result.
    bool dz16 = false;
    if constexpr (std::is_same_v<T, float>)
      dz16 = half && conv2d_bf16_direct(xv.shape(), wv.shape(), p) &&
             (!nw.requires_grad || conv2d_bf16_direct_weight_grad(xv.shape(), wv.shape(), p));
    TensorT<uint16_t> dzh = dz16 ? TensorT<uint16_t>::empty(rs) : TensorT<uint16_t>();
    // An fp32 dz without the pool overwrites n.grad, this node's own buffer (accumulate gives every
    // node a private one). With the pool, n.grad is the pooled gradient and dz is new.
    TensorT<T> dz = dz16 ? TensorT<T>() : pool ? TensorT<T>::empty(rs) : n.grad;
    if constexpr (std::is_same_v<T, float>) {
      if (dz16 && pool) relu_batchnorm_pool_train_backward(rh, n.grad, am, gv, mean, invstd, dzh, dg, dbeta, nb ? &db : nullptr);
      else if (dz16) relu_batchnorm_train_backward(rh, n.grad, gv, mean, invstd, dzh, dg, dbeta, nb ? &db : nullptr);
      else if (pool && half) relu_batchnorm_pool_train_backward(rh, n.grad, am, gv, mean, invstd, dz, dg, dbeta, nb ? &db : nullptr);
      else if (pool) relu_batchnorm_pool_train_backward(r, n.grad, am, gv, mean, invstd, dz, dg, dbeta, nb ? &db : nullptr);
      else if (half) relu_batchnorm_train_backward(rh, n.grad, gv, mean, invstd, dz, dg, dbeta, nb ? &db : nullptr);
      else relu_batchnorm_train_backward(r, n.grad, gv, mean, invstd, dz, dg, dbeta, nb ? &db : nullptr);
    } else {
      if (pool) relu_batchnorm_pool_train_backward(r, n.grad, am, gv, mean, invstd, dz, dg, dbeta, nb ? &db : nullptr);
      else relu_batchnorm_train_backward(r, n.grad, gv, mean, invstd, dz, dg, dbeta, nb ? &db : nullptr);
    }
    // The incoming gradient (dz keeps it where it is dz), the argmax and r are used up.
    n.grad = TensorT<T>();
    am = TensorT<uint8_t>();
    r = TensorT<T>();
    rh = TensorT<uint16_t>();
    accumulate(*n.parents[2], std::move(dg));
    accumulate(*n.parents[3], std::move(dbeta));
    if (nb) accumulate(*nb, std::move(db));
    if (nw.requires_grad) {
      TensorT<T> dw = TensorT<T>::empty(wv.shape());
      if constexpr (std::is_same_v<T, float>)
        if (dz16) conv2d_backward_weight_bf16(Bf16Source(xv.data()), Bf16Source(dzh.data()), xv.shape(), dw);
      if (!dz16) conv2d_backward_weight(xv, dz, p, dw, static_cast<TensorT<T>*>(nullptr), prec);
      accumulate(nw, std::move(dw));
    }
    if (nx.requires_grad)
      accumulate_with(nx, xv.shape(), [&](TensorT<T>& g) {
        if constexpr (std::is_same_v<T, float>)
          if (dz16) return conv2d_backward_input_bf16(Bf16Source(dzh.data()), wv, g);
        conv2d_backward_input(dz, wv, p, g, prec);
      });
  });
}
}  // namespace

namespace {
// Images per chunk where a batch is processed in parts: about 16 MB of fp32 scratch (one image at
// the event branch's first level, 64 x 256 x 256).
int64_t chunk_images(int64_t values_per_image) {
  return std::max<int64_t>(1, (int64_t{4} << 20) / std::max<int64_t>(values_per_image, 1));
}

void bf16_to_float_images(const TensorT<uint16_t>& h, int64_t n0, int64_t n1, Tensor& out) {
  const int64_t per = h.numel() / h.dim(0);
  const uint16_t* src = h.data() + n0 * per;
  float* dst = out.data();
  parallel_for(0, (n1 - n0) * per, 1 << 16, [&](int64_t i0, int64_t i1) {
    for (int64_t i = i0; i < i1; ++i) dst[i] = bf16_to_float(src[i]);
  });
}

// An AffineValue as the direct bf16 kernels read it: the saved bits (or floats) through the affine.
Bf16Source source_of(const AffineValue& a) {
  return a.h.defined() ? Bf16Source(a.h.data(), a.scale.data(), a.shift.data())
                       : Bf16Source(a.f.data(), a.scale.data(), a.shift.data());
}

// The fused VGG block in float (optionally with the 2x2 max-pool after it), built so a training
// step holds each activation once:
// - the output is an AffineValue over r (fp32, or bf16 bits on the bf16 path): the next block reads
//   r and the affine, and its input is recomputed per chunk of images when it needs it (forward
//   conv, grad-weight); nothing keeps a second full-resolution copy; the bf16 3x3 conv writes r's
//   bits and BatchNorm's sums from its epilogue, so no fp32 r exists at all (the statistics are
//   E[x^2] - mean^2 in double there, two passes over fp32 r elsewhere);
// - with the pool, the full-resolution BN output is never stored (pooled from r), and the backward takes
//   the pooled gradient straight into BN's backward (no full-resolution dy), which finds each
//   window's maximum again from r and the affine (no argmax kept);
// - the backward drops r once BN's backward has run, and the input once grad-weight has run, and
//   on the bf16 path writes dz as bf16 bits (what the GEMMs read anyway).
Var fused_block(const Var& x, const Var& w, const Var& b, const Var& gamma, const Var& beta, Tensor* running_mean,
                Tensor* running_var, const Conv2dParams& p, const BatchNormParams& bp, Precision prec, bool pool) {
  const char* op = pool ? "conv_relu_bn_pool_train" : "conv_relu_bn_train";
  const Shape xs = x.shape();
  if (xs.size() != 4 || w.shape().size() != 4 || xs[1] != w.shape()[1])
    fail(op, "input ", shape_str(xs), " and weight ", shape_str(w.shape()),
         " do not match: need x [N,C,H,W] and w [M,C,KH,KW]");
  const bool half = effective_precision(prec) == Precision::kBf16;
  std::shared_ptr<const AffineValue> xa = x.node()->affine;
  const bool have_value = x.node()->value.defined();
  const Shape rs = conv2d_output_shape(xs, w.shape(), p);
  const int64_t N = xs[0], C = xs[1], H = xs[2], W = xs[3], M = rs[1];
  if (pool && (rs[2] < 2 || rs[3] < 2)) fail(op, "output ", shape_str(rs), " is smaller than 2x2");
  const int64_t k = chunk_images(std::max(C * H * W, M * rs[2] * rs[3]));
  const Tensor* bias = b.defined() ? &b.value() : nullptr;
  // bf16 3x3: the direct kernels read the compact forms themselves (no fp32 copy, no chunks), and
  // the forward's epilogue writes r as bf16 bits with BatchNorm's sums: no fp32 r at all.
  const bool direct = half && conv2d_bf16_direct(xs, w.shape(), p);
  Tensor mean = Tensor::empty({M}), invstd = Tensor::empty({M}), scale = Tensor::empty({M}), shift = Tensor::empty({M});
  auto av = std::make_shared<AffineValue>();
  av->shape = rs;
  av->scale = scale;
  av->shift = shift;
  if (direct) {
    const Bf16Source src = have_value ? Bf16Source(x.node()->value.data()) : source_of(*xa);
    TensorT<uint16_t> rh = TensorT<uint16_t>::empty(rs);
    std::vector<double> sums;
    conv2d_forward_bf16_stats(src, xs, w.value(), bias, rh, sums, /*relu=*/true);
    batchnorm2d_train_stats(sums.data(), N * rs[2] * rs[3], gamma.value(), beta.value(), bp, mean, invstd,
                            running_mean, running_var, scale, shift);
    av->h = rh;
  } else {
    Tensor r = Tensor::empty(rs);
    if (have_value) {
      conv2d_forward(x.node()->value, w.value(), bias, p, r, prec, /*relu=*/true);
    } else {
      Tensor scratch = Tensor::empty({std::min(k, N), C, H, W});
      for (int64_t n0 = 0; n0 < N; n0 += k) {
        const int64_t n1 = std::min(N, n0 + k);
        Tensor xc = scratch.slice_batch(0, n1 - n0), rc = r.slice_batch(n0, n1);
        xa->materialize(n0, n1, xc.data());
        conv2d_forward(xc, w.value(), bias, p, rc, prec, /*relu=*/true);
      }
    }
    TensorT<uint16_t> rh = half ? TensorT<uint16_t>::empty(rs) : TensorT<uint16_t>();
    Tensor no_y;
    batchnorm2d_train_forward(r, gamma.value(), beta.value(), bp, no_y, mean, invstd, running_mean, running_var,
                              half ? &rh : nullptr, &scale, &shift);
    if (half) av->h = rh;
    else av->f = r;
  }
  Tensor out;
  if (pool) {
    // Pooled straight from r and the affine (the bits of materialize + max-pool): the BN output is
    // never stored. The argmax is not kept (a chunk's scratch): the backward finds the window
    // maxima again from r and the affine.
    out = Tensor::empty({N, M, rs[2] / 2, rs[3] / 2});
    TensorT<uint8_t> am = TensorT<uint8_t>::empty({std::min(k, N), M, rs[2] / 2, rs[3] / 2});
    const int64_t HW = rs[2] * rs[3];
    for (int64_t n0 = 0; n0 < N; n0 += k) {
      const int64_t n1 = std::min(N, n0 + k), at = n0 * M * HW;
      float* oc = out.slice_batch(n0, n1).data();
      if (av->h.defined())
        affine_maxpool2x2(av->h.data() + at, n1 - n0, M, rs[2], rs[3], av->scale.data(), av->shift.data(), oc, am.data());
      else
        affine_maxpool2x2(av->f.data() + at, n1 - n0, M, rs[2], rs[3], av->scale.data(), av->shift.data(), oc, am.data());
    }
  }
  std::vector<Var> in{x, w, gamma, beta};
  const bool has_b = b.defined();
  if (has_b) in.push_back(b);
  // The input is saved in its compact form when it has one (shared with the block that made it). On
  // the bf16 path another computed input (a max-pool's output) is saved as bf16 bits: the operand
  // the GEMMs read (rounding again is exact), at half the memory. A leaf stays as the caller holds it.
  Tensor xv;
  if (!xa && half && !x.node()->is_leaf) {
    auto q = std::make_shared<AffineValue>();
    q->shape = xs;
    q->h = TensorT<uint16_t>::empty(xs);
    q->scale = Tensor::full({C}, 1.f);
    q->shift = Tensor({C});
    const float* src = x.value().data();
    uint16_t* dst = q->h.data();
    parallel_for(0, x.value().numel(), 1 << 16, [&](int64_t i0, int64_t i1) {
      floats_to_bf16(src + i0, i1 - i0, dst + i0);
    });
    xa = std::move(q);
  } else if (!xa) {
    xv = x.value();
  }
  Tensor wv = w.value(), gv = gamma.value();
  Var y = record<float>(op, std::move(out), in,
                        [xa, xv, xs, wv, gv, av, mean, invstd, p, prec, pool, has_b, k, direct](Node<float>& n) mutable {
    Node<float>& nx = *n.parents[0];
    Node<float>& nw = *n.parents[1];
    Node<float>* nb = has_b ? n.parents[4].get() : nullptr;
    const int64_t N = xs[0], M = gv.numel();
    const Shape rs = av->shape;
    Tensor dg = Tensor::empty({M}), dbeta = Tensor::empty({M}), db = Tensor::empty({M});
    Tensor dzf;
    TensorT<uint16_t> dzh;
    // Both direct kernels read dz as bf16 bits (half implies r saved as bits, av->h): dz is written
    // so whenever grad-weight runs there too.
    const bool direct_dw = direct && conv2d_bf16_direct_weight_grad(xs, wv.shape(), p);
    const bool dz16 = direct && (!nw.requires_grad || direct_dw);
    if (pool) {
      if (av->h.defined()) {
        dzh = TensorT<uint16_t>::empty(rs);
        relu_batchnorm_pool_train_backward(av->h, n.grad, av->scale, av->shift, gv, mean, invstd, dzh, dg, dbeta, nb ? &db : nullptr);
      } else {
        dzf = Tensor::empty(rs);
        relu_batchnorm_pool_train_backward(av->f, n.grad, av->scale, av->shift, gv, mean, invstd, dzf, dg, dbeta, nb ? &db : nullptr);
      }
      n.grad = Tensor();
    } else if (dz16) {
      // The incoming gradient as bf16 bits (grad16, from the next block's grad-input) or fp32.
      dzh = TensorT<uint16_t>::empty(rs);
      if (n.grad16.defined()) relu_batchnorm_train_backward(av->h, n.grad16, gv, mean, invstd, dzh, dg, dbeta, nb ? &db : nullptr);
      else relu_batchnorm_train_backward(av->h, n.grad, gv, mean, invstd, dzh, dg, dbeta, nb ? &db : nullptr);
      n.grad = Tensor();
      n.grad16 = TensorT<uint16_t>();
    } else if (n.grad16.defined()) {
      // bf16 bits in, bf16 bits out (no fp32 dz beside them): the bf16 GEMMs round dz to these bits anyway.
      dzh = TensorT<uint16_t>::empty(rs);
      relu_batchnorm_train_backward(av->h, n.grad16, gv, mean, invstd, dzh, dg, dbeta, nb ? &db : nullptr);
      n.grad16 = TensorT<uint16_t>();
    } else {
      // n.grad is this node's own buffer (accumulate gives every node a private one): dz overwrites it.
      if (av->h.defined()) relu_batchnorm_train_backward(av->h, n.grad, gv, mean, invstd, n.grad, dg, dbeta, nb ? &db : nullptr);
      else relu_batchnorm_train_backward(av->f, n.grad, gv, mean, invstd, n.grad, dg, dbeta, nb ? &db : nullptr);
      dzf = n.grad;
    }
    av.reset();
    accumulate(*n.parents[2], std::move(dg));
    accumulate(*n.parents[3], std::move(dbeta));
    if (nb) accumulate(*nb, std::move(db));
    // Grad-weight first, then x goes, then grad-input allocates dx: x and dx are never held
    // together, at the price of converting bf16 dz chunks twice (a cheap pass; merging the two
    // loops raised batch 32's peak RSS by 35 MB, past the 1.45 GB target).
    const bool chunked = xa || dzh.defined();
    Tensor dz_scratch, x_scratch;
    auto dz_chunk = [&](int64_t n0, int64_t n1) {
      if (dzf.defined()) return dzf.slice_batch(n0, n1);
      if (!dz_scratch.defined()) dz_scratch = Tensor::empty({std::min(k, N), rs[1], rs[2], rs[3]});
      Tensor t = dz_scratch.slice_batch(0, n1 - n0);
      bf16_to_float_images(dzh, n0, n1, t);
      return t;
    };
    auto x_chunk = [&](int64_t n0, int64_t n1) {
      if (xv.defined()) return xv.slice_batch(n0, n1);
      if (!x_scratch.defined()) x_scratch = Tensor::empty({std::min(k, N), xs[1], xs[2], xs[3]});
      Tensor t = x_scratch.slice_batch(0, n1 - n0);
      xa->materialize(n0, n1, t.data());
      return t;
    };
    if (nw.requires_grad) {
      Tensor dw = Tensor::empty(wv.shape());
      if (direct_dw) {
        conv2d_backward_weight_bf16(xa ? source_of(*xa) : Bf16Source(xv.data()), Bf16Source(dzh.data()), xs, dw);
      } else if (!chunked) {
        conv2d_backward_weight(xv, dzf, p, dw, static_cast<Tensor*>(nullptr), prec);
      } else {
        Tensor part = Tensor::empty(wv.shape());
        for (int64_t n0 = 0; n0 < N; n0 += k) {  // chunks summed in order: thread-count independent
          const int64_t n1 = std::min(N, n0 + k);
          conv2d_backward_weight(x_chunk(n0, n1), dz_chunk(n0, n1), p, n0 ? part : dw, static_cast<Tensor*>(nullptr), prec);
          if (n0)
            for (int64_t i = 0; i < dw.numel(); ++i) dw[i] += part[i];
        }
      }
      accumulate(nw, std::move(dw));
    }
    xa.reset();
    xv = Tensor();
    x_scratch = Tensor();
    // A lean block's output takes its gradient as bf16 bits when this is the first to arrive: the
    // kernel rounds it in its epilogue, and the block's BN backward reads half the bytes.
    if (nx.requires_grad && dz16 && nx.bf16_grad_ok && !nx.grad.defined() && !nx.grad16.defined()) {
      nx.grad16 = TensorT<uint16_t>::empty(xs);
      conv2d_backward_input_bf16(Bf16Source(dzh.data()), wv, nx.grad16);
    } else if (nx.requires_grad)
      accumulate_with(nx, xs, [&](Tensor& g) {
        if (dz16) {
          conv2d_backward_input_bf16(Bf16Source(dzh.data()), wv, g);
          return;
        }
        if (!dzh.defined()) {
          conv2d_backward_input(dzf, wv, p, g, prec);
          return;
        }
        for (int64_t n0 = 0; n0 < N; n0 += k) {
          const int64_t n1 = std::min(N, n0 + k);
          Tensor gc = g.slice_batch(n0, n1);
          conv2d_backward_input(dz_chunk(n0, n1), wv, p, gc, prec);
        }
      });
  });
  if (!pool) {
    y.node()->affine = av;
    y.node()->bf16_grad_ok = half;  // its backward reads a bf16 gradient (r is bf16 bits then)
    detail::profile_set_shape(y.node()->profile_row, rs);
  }
  return y;
}
}  // namespace

namespace {
std::atomic<ActivationMemory> g_activation_memory{ActivationMemory::kFast};
}

void set_activation_memory(ActivationMemory m) {
  g_activation_memory.store(m);
  set_block_cache_bounded(m == ActivationMemory::kLean);
}
ActivationMemory activation_memory() { return g_activation_memory.load(); }
ActivationMemory parse_activation_memory(const std::string& s, const char* what) {
  if (s == "fast") return ActivationMemory::kFast;
  if (s == "lean") return ActivationMemory::kLean;
  fail("activation memory", what, " '", s, "' is not one of: fast, lean");
}

template <class T>
VarT<T> conv_relu_bn_train(const VarT<T>& x, const VarT<T>& w, const VarT<T>& b, const VarT<T>& gamma,
                           const VarT<T>& beta, TensorT<T>* running_mean, TensorT<T>* running_var,
                           const Conv2dParams& p, const BatchNormParams& bp, Precision prec) {
  if constexpr (std::is_same_v<T, float>)
    if (activation_memory() == ActivationMemory::kLean)
      return fused_block(x, w, b, gamma, beta, running_mean, running_var, p, bp, prec, /*pool=*/false);
  return conv_relu_bn_train_exact(x, w, b, gamma, beta, running_mean, running_var, p, bp, prec, /*pool=*/false);
}

template <class T>
VarT<T> conv_relu_bn_pool_train(const VarT<T>& x, const VarT<T>& w, const VarT<T>& b, const VarT<T>& gamma,
                                const VarT<T>& beta, TensorT<T>* running_mean, TensorT<T>* running_var,
                                const Conv2dParams& p, const BatchNormParams& bp, Precision prec) {
  if constexpr (std::is_same_v<T, float>)
    if (activation_memory() == ActivationMemory::kLean)
      return fused_block(x, w, b, gamma, beta, running_mean, running_var, p, bp, prec, /*pool=*/true);
  return conv_relu_bn_train_exact(x, w, b, gamma, beta, running_mean, running_var, p, bp, prec, /*pool=*/true);
}

template <class T>
VarT<T> batchnorm2d(const VarT<T>& x, const VarT<T>& gamma, const VarT<T>& beta,
                    TensorT<T>* running_mean, TensorT<T>* running_var, bool training,
                    const BatchNormParams& p) {
  TensorT<T> y = TensorT<T>::empty(x.shape());
  if (!training) {
    if (!running_mean || !running_var) fail("batchnorm2d", "eval mode needs running stats");
    batchnorm2d_eval_forward(x.value(), gamma.value(), beta.value(), *running_mean, *running_var, p, y);
    // Eval mode is an affine map per channel: y = gamma * is * (x - running_mean) + beta.
    const int64_t C = x.shape()[1];
    TensorT<T> is = TensorT<T>::empty({C}), xv = x.value(), gv = gamma.value();
    for (int64_t c = 0; c < C; ++c)
      is[c] = static_cast<T>(1.0 / std::sqrt(static_cast<double>((*running_var)[c]) + p.eps));
    TensorT<T> rm = running_mean->clone();
    return record<T>("batchnorm2d_eval", std::move(y), {x, gamma, beta}, [is, xv, gv, rm](Node<T>& n) {
      const int64_t N = xv.dim(0), C = xv.dim(1), HW = xv.dim(2) * xv.dim(3);
      TensorT<T> dx = TensorT<T>::empty(xv.shape()), dg({C}), db({C});
      for (int64_t i = 0; i < N * C; ++i) {
        const int64_t c = i % C;
        const T sc = gv[c] * is[c];
        for (int64_t k = 0; k < HW; ++k) {
          const T gi = n.grad[i * HW + k];
          dx[i * HW + k] = gi * sc;
          db[c] += gi;
          dg[c] += gi * (xv[i * HW + k] - rm[c]) * is[c];
        }
      }
      accumulate(*n.parents[0], std::move(dx));
      accumulate(*n.parents[1], std::move(dg));
      accumulate(*n.parents[2], std::move(db));
    });
  }
  const int64_t C = x.shape()[1];
  TensorT<T> mean = TensorT<T>::empty({C}), invstd = TensorT<T>::empty({C});
  batchnorm2d_train_forward(x.value(), gamma.value(), beta.value(), p, y, mean, invstd, running_mean,
                            running_var);
  TensorT<T> xv = x.value(), gv = gamma.value();
  return record<T>("batchnorm2d", std::move(y), {x, gamma, beta}, [xv, gv, mean, invstd](Node<T>& n) {
    TensorT<T> dx = TensorT<T>::empty(xv.shape()), dg = TensorT<T>::empty(gv.shape()),
               db = TensorT<T>::empty(gv.shape());
    batchnorm2d_train_backward(xv, n.grad, gv, mean, invstd, dx, dg, db);
    accumulate(*n.parents[0], std::move(dx));
    accumulate(*n.parents[1], std::move(dg));
    accumulate(*n.parents[2], std::move(db));
  });
}

template <class T>
VarT<T> maxpool2x2(const VarT<T>& x) {
  check_ndim("maxpool2x2", "input", x.value(), 4);
  const Shape& s = x.shape();
  TensorT<T> y = TensorT<T>::empty({s[0], s[1], s[2] / 2, s[3] / 2});
  TensorT<uint8_t> am = TensorT<uint8_t>::empty(y.shape());  // one byte a window: what backward keeps
  maxpool2x2_forward(x.value(), y, am);
  Shape xs = s;
  return record<T>("maxpool2x2", std::move(y), {x}, [am, xs](Node<T>& n) {
    accumulate_with(*n.parents[0], xs, [&](TensorT<T>& g) { maxpool2x2_backward(n.grad, am, g); });
  });
}

template <class T>
VarT<T> softmax_channels(const VarT<T>& x) {
  TensorT<T> y = TensorT<T>::empty(x.shape());
  softmax_channels_forward(x.value(), y);
  TensorT<T> yv = y;
  return record<T>("softmax_channels", std::move(y), {x}, [yv](Node<T>& n) {
    accumulate_with(*n.parents[0], yv.shape(), [&](TensorT<T>& g) { softmax_channels_backward(yv, n.grad, g); });
  });
}

template <class T>
VarT<T> log_softmax_channels(const VarT<T>& x) {
  TensorT<T> y = TensorT<T>::empty(x.shape());
  log_softmax_channels_forward(x.value(), y);
  TensorT<T> yv = y;
  return record<T>("log_softmax_channels", std::move(y), {x}, [yv](Node<T>& n) {
    accumulate_with(*n.parents[0], yv.shape(),
                    [&](TensorT<T>& g) { log_softmax_channels_backward(yv, n.grad, g); });
  });
}

template <class T>
VarT<T> depth_to_space(const VarT<T>& x, int64_t r) {
  check_ndim("depth_to_space", "input", x.value(), 4);
  const Shape& s = x.shape();
  if (r < 1 || s[1] % (r * r)) fail("depth_to_space", "channels ", s[1], " not divisible by ", r * r);
  TensorT<T> y = TensorT<T>::empty({s[0], s[1] / (r * r), s[2] * r, s[3] * r});
  evn::depth_to_space(x.value(), r, y);
  Shape xs = s;
  return record<T>("depth_to_space", std::move(y), {x}, [xs, r](Node<T>& n) {
    accumulate_with(*n.parents[0], xs, [&](TensorT<T>& g) { space_to_depth(n.grad, r, g); });
  });
}

template <class T>
VarT<T> l2_normalize_channels(const VarT<T>& x, double eps) {
  check_ndim("l2_normalize_channels", "input", x.value(), 4);
  const Shape& s = x.shape();
  TensorT<T> y = TensorT<T>::empty(s), norm = TensorT<T>::empty({s[0], 1, s[2], s[3]});
  l2_normalize_channels_forward(x.value(), eps, y, norm);
  TensorT<T> yv = y;
  return record<T>("l2_normalize_channels", std::move(y), {x}, [yv, norm, eps](Node<T>& n) {
    accumulate_with(*n.parents[0], yv.shape(),
                    [&](TensorT<T>& g) { l2_normalize_channels_backward(yv, norm, n.grad, eps, g); });
  });
}

template <class T>
VarT<T> bilinear_sample(const VarT<T>& map, const TensorT<T>& points) {
  check_ndim("bilinear_sample", "map", map.value(), 3);
  check_ndim("bilinear_sample", "points", points, 2);
  TensorT<T> out = TensorT<T>::empty({points.dim(0), map.shape()[0]});
  evn::bilinear_sample(map.value(), points, out);
  Shape ms = map.shape();
  return record<T>("bilinear_sample", std::move(out), {map}, [ms, points](Node<T>& n) {
    TensorT<T> g(ms);
    bilinear_sample_adjoint(n.grad, points, g);
    accumulate(*n.parents[0], std::move(g));
  });
}

template <class T>
VarT<T> gather_pixels(const VarT<T>& x, const std::vector<std::pair<int64_t, int64_t>>& idx) {
  check_ndim("gather_pixels", "input", x.value(), 3);
  const int64_t C = x.shape()[0], H = x.shape()[1], W = x.shape()[2], P = static_cast<int64_t>(idx.size());
  for (int64_t p = 0; p < P; ++p) {
    const auto [u, v] = idx[static_cast<size_t>(p)];
    if (u < 0 || u >= W || v < 0 || v >= H)
      fail("gather_pixels", "point ", p, " = (", u, ", ", v, ") outside the ", W, "x", H, " map");
  }
  TensorT<T> out = TensorT<T>::empty({P, C});
  for (int64_t p = 0; p < P; ++p)
    for (int64_t c = 0; c < C; ++c)
      out[p * C + c] = x.value()[(c * H + idx[p].second) * W + idx[p].first];
  Shape xs = x.shape();
  return record<T>("gather_pixels", std::move(out), {x}, [xs, idx](Node<T>& n) {
    const int64_t C = xs[0], H = xs[1], W = xs[2];
    TensorT<T> g(xs);
    for (size_t p = 0; p < idx.size(); ++p)
      for (int64_t c = 0; c < C; ++c)
        g[(c * H + idx[p].second) * W + idx[p].first] += n.grad[static_cast<int64_t>(p) * C + c];
    accumulate(*n.parents[0], std::move(g));
  });
}

template <class T>
VarT<T> pad2d(const VarT<T>& x, const Padding& p, PadMode mode) {
  check_ndim("pad2d", "input", x.value(), 4);
  const Shape& s = x.shape();
  TensorT<T> y = TensorT<T>::empty({s[0], s[1], s[2] + p.top + p.bottom, s[3] + p.left + p.right});
  pad2d_forward(x.value(), p, mode, y);
  Shape xs = s;
  return record<T>("pad2d", std::move(y), {x}, [xs, p, mode](Node<T>& n) {
    accumulate_with(*n.parents[0], xs, [&](TensorT<T>& g) { pad2d_backward(n.grad, p, mode, g); });
  });
}

// ---------------------------------------------------------------- broadcasting arithmetic
namespace {

struct Broadcast {
  Shape out;
  std::vector<int64_t> sa, sb;  // strides of a and b over out's index (0 on broadcast dims)
  bool same = false;
};

Broadcast broadcast(const char* op, const Shape& a, const Shape& b) {
  if (a.size() != b.size())
    fail(op, "cannot broadcast ", shape_str(a), " with ", shape_str(b), " (ranks differ)");
  Broadcast r;
  r.same = a == b;
  const size_t nd = a.size();
  r.out.resize(nd);
  r.sa.assign(nd, 0);
  r.sb.assign(nd, 0);
  int64_t ka = 1, kb = 1;
  for (size_t i = nd; i-- > 0;) {
    if (a[i] != b[i] && a[i] != 1 && b[i] != 1)
      fail(op, "cannot broadcast ", shape_str(a), " with ", shape_str(b), " at dim ", i);
    r.out[i] = std::max(a[i], b[i]);
    r.sa[i] = a[i] == 1 ? 0 : ka;
    r.sb[i] = b[i] == 1 ? 0 : kb;
    ka *= a[i];
    kb *= b[i];
  }
  return r;
}

// Calls f(i_out, i_a, i_b) over all output elements in order.
template <class F>
void for_each_bcast(const Broadcast& bc, F&& f) {
  const int64_t total = shape_numel(bc.out);
  if (bc.same) {
    for (int64_t i = 0; i < total; ++i) f(i, i, i);
    return;
  }
  const size_t nd = bc.out.size();
  std::vector<int64_t> idx(nd, 0);
  int64_t ia = 0, ib = 0;
  for (int64_t i = 0; i < total; ++i) {
    f(i, ia, ib);
    for (size_t d = nd; d-- > 0;) {
      ++idx[d];
      ia += bc.sa[d];
      ib += bc.sb[d];
      if (idx[d] < bc.out[d]) break;
      ia -= bc.sa[d] * idx[d];
      ib -= bc.sb[d] * idx[d];
      idx[d] = 0;
    }
  }
}

enum class Bin { kAdd, kSub, kMul, kDiv };

template <class T>
VarT<T> binary(const char* op, Bin kind, const VarT<T>& a, const VarT<T>& b) {
  const Broadcast bc = broadcast(op, a.shape(), b.shape());
  TensorT<T> y = TensorT<T>::empty(bc.out);
  const TensorT<T>& av = a.value();
  const TensorT<T>& bv = b.value();
  for_each_bcast(bc, [&](int64_t i, int64_t ia, int64_t ib) {
    switch (kind) {
      case Bin::kAdd: y[i] = av[ia] + bv[ib]; break;
      case Bin::kSub: y[i] = av[ia] - bv[ib]; break;
      case Bin::kMul: y[i] = av[ia] * bv[ib]; break;
      case Bin::kDiv: y[i] = av[ia] / bv[ib]; break;
    }
  });
  TensorT<T> ak = av, bk = bv;
  return record<T>(op, std::move(y), {a, b}, [bc, kind, ak, bk](Node<T>& n) {
    Node<T>& na = *n.parents[0];
    Node<T>& nb = *n.parents[1];
    TensorT<T> ga, gb;
    if (na.requires_grad) ga = TensorT<T>(ak.shape());
    if (nb.requires_grad) gb = TensorT<T>(bk.shape());
    for_each_bcast(bc, [&](int64_t i, int64_t ia, int64_t ib) {
      const T g = n.grad[i];
      T da = 0, db = 0;
      switch (kind) {
        case Bin::kAdd: da = g; db = g; break;
        case Bin::kSub: da = g; db = -g; break;
        case Bin::kMul: da = g * bk[ib]; db = g * ak[ia]; break;
        case Bin::kDiv: da = g / bk[ib]; db = -g * ak[ia] / (bk[ib] * bk[ib]); break;
      }
      if (ga.defined()) ga[ia] += da;
      if (gb.defined()) gb[ib] += db;
    });
    if (ga.defined()) accumulate(na, std::move(ga));
    if (gb.defined()) accumulate(nb, std::move(gb));
  });
}

// Elementwise unary op with derivative from (x, y).
template <class T, class F, class D>
VarT<T> unary(const char* op, const VarT<T>& a, F&& f, D&& df) {
  TensorT<T> y = TensorT<T>::empty(a.shape());
  const TensorT<T>& x = a.value();
  for (int64_t i = 0; i < x.numel(); ++i) y[i] = f(x[i]);
  TensorT<T> xk = x, yk = y;
  return record<T>(op, std::move(y), {a}, [xk, yk, df](Node<T>& n) {
    accumulate_with(*n.parents[0], xk.shape(), [&](TensorT<T>& g) {
      for (int64_t i = 0; i < xk.numel(); ++i) g[i] = n.grad[i] * df(xk[i], yk[i]);
    });
  });
}

}  // namespace

template <class T> VarT<T> add(const VarT<T>& a, const VarT<T>& b) { return binary("add", Bin::kAdd, a, b); }
template <class T> VarT<T> sub(const VarT<T>& a, const VarT<T>& b) { return binary("sub", Bin::kSub, a, b); }
template <class T> VarT<T> mul(const VarT<T>& a, const VarT<T>& b) { return binary("mul", Bin::kMul, a, b); }
template <class T> VarT<T> div(const VarT<T>& a, const VarT<T>& b) { return binary("div", Bin::kDiv, a, b); }

template <class T> VarT<T> scale(const VarT<T>& a, T s) {
  return unary("scale", a, [s](T x) { return s * x; }, [s](T, T) { return s; });
}
template <class T> VarT<T> add_scalar(const VarT<T>& a, T s) {
  return unary("add_scalar", a, [s](T x) { return x + s; }, [](T, T) { return T(1); });
}
template <class T> VarT<T> square(const VarT<T>& a) {
  return unary("square", a, [](T x) { return x * x; }, [](T x, T) { return 2 * x; });
}
template <class T> VarT<T> abs(const VarT<T>& a) {  // d|x|/dx = sign(x), 0 at 0 (as torch.abs)
  return unary("abs", a, [](T x) { return std::abs(x); }, [](T x, T) { return x > 0 ? T(1) : x < 0 ? T(-1) : T(0); });
}
template <class T> VarT<T> exp(const VarT<T>& a) {
  return unary("exp", a, [](T x) { return std::exp(x); }, [](T, T y) { return y; });
}
template <class T> VarT<T> log(const VarT<T>& a) {
  for (int64_t i = 0; i < a.value().numel(); ++i)
    if (!(a.value()[i] > 0)) fail("log", "input element ", i, " is ", a.value()[i], ", expected > 0");
  return unary("log", a, [](T x) { return std::log(x); }, [](T x, T) { return T(1) / x; });
}

// ---------------------------------------------------------------- reductions
template <class T> VarT<T> sum(const VarT<T>& a) {
  // 8 fixed double lanes, then the lanes in order: vectorised (one serial chain was 28 ms for a
  // batch-32 descriptor map) and the same bits at any thread count.
  const T* v = a.value().data();
  const double s = evn::detail::lane_sum(a.value().numel(), [v](int64_t i) { return static_cast<double>(v[i]); });
  Shape xs = a.shape();
  return record<T>("sum", TensorT<T>::full({1}, static_cast<T>(s)), {a}, [xs](Node<T>& n) {
    accumulate_with(*n.parents[0], xs, [&](TensorT<T>& g) { g.fill(n.grad[0]); });
  });
}

template <class T> VarT<T> mean(const VarT<T>& a) {
  const int64_t n = a.value().numel();
  if (n == 0) fail("mean", "mean of an empty tensor ", shape_str(a.shape()));
  return scale(sum(a), static_cast<T>(1.0 / static_cast<double>(n)));
}

template <class T> VarT<T> sum_dim(const VarT<T>& a, int64_t dim) {
  const Shape xs = a.shape();
  const int64_t nd = static_cast<int64_t>(xs.size());
  if (dim < 0) dim += nd;
  if (dim < 0 || dim >= nd) fail("sum_dim", "dim ", dim, " out of range for ", shape_str(xs));
  int64_t outer = 1, inner = 1;
  for (int64_t i = 0; i < dim; ++i) outer *= xs[static_cast<size_t>(i)];
  for (int64_t i = dim + 1; i < nd; ++i) inner *= xs[static_cast<size_t>(i)];
  const int64_t D = xs[static_cast<size_t>(dim)];
  Shape ys = xs;
  ys[static_cast<size_t>(dim)] = 1;
  TensorT<T> y(ys);
  const TensorT<T>& x = a.value();
  for (int64_t o = 0; o < outer; ++o)
    for (int64_t d = 0; d < D; ++d)
      for (int64_t i = 0; i < inner; ++i) y[o * inner + i] += x[(o * D + d) * inner + i];
  return record<T>("sum_dim", std::move(y), {a}, [xs, outer, inner, D](Node<T>& n) {
    accumulate_with(*n.parents[0], xs, [&](TensorT<T>& g) {
      for (int64_t o = 0; o < outer; ++o)
        for (int64_t d = 0; d < D; ++d)
          for (int64_t i = 0; i < inner; ++i) g[(o * D + d) * inner + i] = n.grad[o * inner + i];
    });
  });
}

template <class T> VarT<T> masked_sum(const VarT<T>& a, const TensorT<T>& mask) {
  if (mask.shape() != a.shape()) return sum(mul(a, constant(mask)));  // a broadcast mask
  // One op: sum(a * mask) without the product map, and its gradient g * mask in one pass.
  const T* av = a.value().data();
  const T* mv = mask.data();
  const double s = evn::detail::lane_sum(a.value().numel(), [av, mv](int64_t i) { return static_cast<double>(av[i] * mv[i]); });
  TensorT<T> m = mask;
  return record<T>("masked_sum", TensorT<T>::full({1}, static_cast<T>(s)), {a}, [m](Node<T>& n) {
    accumulate_with(*n.parents[0], m.shape(), [&](TensorT<T>& g) {
      const T gv = n.grad[0];
      const T* mp = m.data();
      T* gp = g.data();
      parallel_for(0, g.numel(), 1 << 16, [&](int64_t i0, int64_t i1) {
        for (int64_t i = i0; i < i1; ++i) gp[i] = gv * mp[i];
      });
    });
  });
}

template <class T> VarT<T> masked_mean(const VarT<T>& a, const TensorT<T>& mask) {
  // Count the mask as broadcast over a's shape.
  const Broadcast bc = broadcast("masked_mean", a.shape(), mask.shape());
  if (bc.out != a.shape())
    fail("masked_mean", "mask ", shape_str(mask.shape()), " does not broadcast to ", shape_str(a.shape()));
  double cnt = 0;
  for_each_bcast(bc, [&](int64_t, int64_t, int64_t ib) { cnt += mask[ib]; });
  return scale(masked_sum(a, mask), static_cast<T>(1.0 / std::max(cnt, 1.0)));
}

// ---------------------------------------------------------------- structure
template <class T> VarT<T> concat_channels(const std::vector<VarT<T>>& xs) {
  if (xs.empty()) fail("concat_channels", "no inputs");
  const Shape s0 = xs[0].shape();
  if (s0.size() < 2) fail("concat_channels", "inputs need at least 2 dims, got ", shape_str(s0));
  int64_t C = 0;
  for (const auto& x : xs) {
    Shape s = x.shape();
    if (s.size() != s0.size()) fail("concat_channels", "rank mismatch ", shape_str(s0), " vs ", shape_str(s));
    for (size_t d = 0; d < s.size(); ++d)
      if (d != 1 && s[d] != s0[d])
        fail("concat_channels", "shape ", shape_str(s), " does not match ", shape_str(s0), " outside dim 1");
    C += s[1];
  }
  int64_t inner = 1;
  for (size_t d = 2; d < s0.size(); ++d) inner *= s0[d];
  Shape ys = s0;
  ys[1] = C;
  TensorT<T> y = TensorT<T>::empty(ys);
  std::vector<int64_t> offs;
  int64_t off = 0;
  for (const auto& x : xs) {
    offs.push_back(off);
    const int64_t c = x.shape()[1];
    for (int64_t n = 0; n < s0[0]; ++n)
      std::copy(x.value().data() + n * c * inner, x.value().data() + (n + 1) * c * inner,
                y.data() + (n * C + off) * inner);
    off += c;
  }
  return record<T>("concat_channels", std::move(y), xs, [offs, inner, C](Node<T>& n) {
    for (size_t k = 0; k < n.parents.size(); ++k) {
      Node<T>& p = *n.parents[k];
      const Shape& ps = p.value.shape();
      const int64_t c = ps[1];
      accumulate_with(p, ps, [&](TensorT<T>& g) {
        for (int64_t b = 0; b < ps[0]; ++b)
          std::copy(n.grad.data() + (b * C + offs[k]) * inner, n.grad.data() + (b * C + offs[k] + c) * inner,
                    g.data() + b * c * inner);
      });
    }
  });
}

template <class T> VarT<T> slice(const VarT<T>& a, int64_t dim, int64_t start, int64_t end) {
  const Shape xs = a.shape();
  const int64_t nd = static_cast<int64_t>(xs.size());
  if (dim < 0) dim += nd;
  if (dim < 0 || dim >= nd || start < 0 || end < start || end > xs[static_cast<size_t>(dim)])
    fail("slice", "slice(dim ", dim, ", ", start, ":", end, ") out of range for ", shape_str(xs));
  int64_t outer = 1, inner = 1;
  for (int64_t i = 0; i < dim; ++i) outer *= xs[static_cast<size_t>(i)];
  for (int64_t i = dim + 1; i < nd; ++i) inner *= xs[static_cast<size_t>(i)];
  const int64_t D = xs[static_cast<size_t>(dim)], L = end - start;
  Shape ys = xs;
  ys[static_cast<size_t>(dim)] = L;
  TensorT<T> y = TensorT<T>::empty(ys);
  for (int64_t o = 0; o < outer; ++o)
    std::copy(a.value().data() + (o * D + start) * inner, a.value().data() + (o * D + end) * inner,
              y.data() + o * L * inner);
  return record<T>("slice", std::move(y), {a}, [xs, outer, inner, D, L, start](Node<T>& n) {
    TensorT<T> g(xs);
    for (int64_t o = 0; o < outer; ++o)
      std::copy(n.grad.data() + o * L * inner, n.grad.data() + (o + 1) * L * inner,
                g.data() + (o * D + start) * inner);
    accumulate(*n.parents[0], std::move(g));
  });
}

template <class T> VarT<T> reshape(const VarT<T>& a, const Shape& s) {
  TensorT<T> y = a.value().clone().reshape(s);
  Shape xs = a.shape();
  return record<T>("reshape", std::move(y), {a}, [xs](Node<T>& n) {
    accumulate(*n.parents[0], n.grad.reshape(xs));
  });
}

template <class T> VarT<T> matmul(const VarT<T>& a, const VarT<T>& b, bool trans_b) {
  check_ndim("matmul", "a", a.value(), 2);
  check_ndim("matmul", "b", b.value(), 2);
  const int64_t M = a.shape()[0], K = a.shape()[1];
  const int64_t Kb = trans_b ? b.shape()[1] : b.shape()[0], N = trans_b ? b.shape()[0] : b.shape()[1];
  if (K != Kb)
    fail("matmul", "a ", shape_str(a.shape()), " times b", trans_b ? "^T " : " ", shape_str(b.shape()),
         ": inner sizes ", K, " and ", Kb, " differ");
  TensorT<T> y = TensorT<T>::empty({M, N});
  const Trans tb = trans_b ? Trans::kYes : Trans::kNo;
  gemm(Trans::kNo, tb, M, N, K, T(1), a.value().data(), K, b.value().data(), trans_b ? K : N, T(0),
       y.data(), N);
  TensorT<T> av = a.value(), bv = b.value();
  return record<T>("matmul", std::move(y), {a, b}, [av, bv, M, N, K, trans_b](Node<T>& n) {
    // da = dy b^T (b [K,N]) or dy b (b [N,K]); db = a^T dy, or dy^T a.
    if (n.parents[0]->requires_grad) {
      TensorT<T> da = TensorT<T>::empty({M, K});
      gemm(Trans::kNo, trans_b ? Trans::kNo : Trans::kYes, M, K, N, T(1), n.grad.data(), N, bv.data(),
           trans_b ? K : N, T(0), da.data(), K);
      accumulate(*n.parents[0], std::move(da));
    }
    if (n.parents[1]->requires_grad) {
      TensorT<T> db = TensorT<T>::empty(bv.shape());
      if (trans_b)
        gemm(Trans::kYes, Trans::kNo, N, K, M, T(1), n.grad.data(), N, av.data(), K, T(0), db.data(), K);
      else
        gemm(Trans::kYes, Trans::kNo, K, N, M, T(1), av.data(), K, n.grad.data(), N, T(0), db.data(), N);
      accumulate(*n.parents[1], std::move(db));
    }
  });
}

template <class T> VarT<T> matmul_tn(const VarT<T>& a, const VarT<T>& b) {
  check_ndim("matmul_tn", "a", a.value(), 2);
  check_ndim("matmul_tn", "b", b.value(), 2);
  const int64_t K = a.shape()[0], M = a.shape()[1], N = b.shape()[1];
  if (b.shape()[0] != K)
    fail("matmul_tn", "a^T with a ", shape_str(a.shape()), " times b ", shape_str(b.shape()), ": inner sizes ", K, " and ",
         b.shape()[0], " differ");
  TensorT<T> y = TensorT<T>::empty({M, N});
  gemm(Trans::kYes, Trans::kNo, M, N, K, T(1), a.value().data(), M, b.value().data(), N, T(0), y.data(), N);
  TensorT<T> av = a.value(), bv = b.value();
  return record<T>("matmul_tn", std::move(y), {a, b}, [av, bv, M, N, K](Node<T>& n) {
    // y = a^T b: da = b dy^T [K,M]; db = a dy [K,N].
    if (n.parents[0]->requires_grad) {
      TensorT<T> da = TensorT<T>::empty({K, M});
      gemm(Trans::kNo, Trans::kYes, K, M, N, T(1), bv.data(), N, n.grad.data(), N, T(0), da.data(), M);
      accumulate(*n.parents[0], std::move(da));
    }
    if (n.parents[1]->requires_grad) {
      TensorT<T> db = TensorT<T>::empty({K, N});
      gemm(Trans::kNo, Trans::kNo, K, N, M, T(1), av.data(), M, n.grad.data(), N, T(0), db.data(), N);
      accumulate(*n.parents[1], std::move(db));
    }
  });
}

#define EVN_INST(T)                                                                                   \
  template VarT<T> conv2d<T>(const VarT<T>&, const VarT<T>&, const VarT<T>&, const Conv2dParams&, Precision); \
  template VarT<T> relu<T>(const VarT<T>&);                                                   \
  template VarT<T> conv_relu_bn_train<T>(const VarT<T>&, const VarT<T>&, const VarT<T>&, const VarT<T>&,       \
                                         const VarT<T>&, TensorT<T>*, TensorT<T>*, const Conv2dParams&,         \
                                         const BatchNormParams&, Precision);                                                           \
  template VarT<T> conv_relu_bn_pool_train<T>(const VarT<T>&, const VarT<T>&, const VarT<T>&, const VarT<T>&,  \
                                              const VarT<T>&, TensorT<T>*, TensorT<T>*, const Conv2dParams&,    \
                                              const BatchNormParams&, Precision);                               \
  template VarT<T> batchnorm2d<T>(const VarT<T>&, const VarT<T>&, const VarT<T>&, TensorT<T>*,        \
                                  TensorT<T>*, bool, const BatchNormParams&);                         \
  template VarT<T> maxpool2x2<T>(const VarT<T>&);                                                     \
  template VarT<T> softmax_channels<T>(const VarT<T>&);                                               \
  template VarT<T> log_softmax_channels<T>(const VarT<T>&);                                           \
  template VarT<T> depth_to_space<T>(const VarT<T>&, int64_t);                                        \
  template VarT<T> l2_normalize_channels<T>(const VarT<T>&, double);                                  \
  template VarT<T> bilinear_sample<T>(const VarT<T>&, const TensorT<T>&);                             \
  template VarT<T> gather_pixels<T>(const VarT<T>&, const std::vector<std::pair<int64_t, int64_t>>&); \
  template VarT<T> pad2d<T>(const VarT<T>&, const Padding&, PadMode);                                 \
  template VarT<T> add<T>(const VarT<T>&, const VarT<T>&);                                            \
  template VarT<T> sub<T>(const VarT<T>&, const VarT<T>&);                                            \
  template VarT<T> mul<T>(const VarT<T>&, const VarT<T>&);                                            \
  template VarT<T> div<T>(const VarT<T>&, const VarT<T>&);                                            \
  template VarT<T> scale<T>(const VarT<T>&, T);                                                       \
  template VarT<T> add_scalar<T>(const VarT<T>&, T);                                                  \
  template VarT<T> square<T>(const VarT<T>&);                                                         \
  template VarT<T> abs<T>(const VarT<T>&);                                                            \
  template VarT<T> exp<T>(const VarT<T>&);                                                            \
  template VarT<T> log<T>(const VarT<T>&);                                                            \
  template VarT<T> sum<T>(const VarT<T>&);                                                            \
  template VarT<T> mean<T>(const VarT<T>&);                                                           \
  template VarT<T> sum_dim<T>(const VarT<T>&, int64_t);                                               \
  template VarT<T> masked_sum<T>(const VarT<T>&, const TensorT<T>&);                                  \
  template VarT<T> masked_mean<T>(const VarT<T>&, const TensorT<T>&);                                 \
  template VarT<T> concat_channels<T>(const std::vector<VarT<T>>&);                                   \
  template VarT<T> slice<T>(const VarT<T>&, int64_t, int64_t, int64_t);                               \
  template VarT<T> reshape<T>(const VarT<T>&, const Shape&);                                          \
  template VarT<T> matmul<T>(const VarT<T>&, const VarT<T>&, bool);                                   \
  template VarT<T> matmul_tn<T>(const VarT<T>&, const VarT<T>&);
EVN_INST(float)
EVN_INST(double)
#undef EVN_INST

}  // namespace evn::ag
