#include "train/pretrain_losses.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <type_traits>
#include <vector>

#include "core/error.h"
#include "core/gemm.h"
#include "core/parallel.h"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace evn::train {

using ag::VarT;

namespace {

template <class T> void check_cells(const char* op, const Shape& s, const TensorT<T>& m) {
  if (s.size() != 4 || m.ndim() != 4 || m.shape()[0] != s[0] || m.shape()[1] != 1 || m.shape()[2] != s[2] ||
      m.shape()[3] != s[3])
    fail(op, "map ", shape_str(s), " and cell mask ", shape_str(m.shape()), " disagree (expected [B,1,Hc,Wc])");
}

template <class T> double mask_sum(const TensorT<T>& m) {
  double s = 0;
  for (int64_t i = 0; i < m.numel(); ++i) s += m[i];
  return s;
}

// One masked row w [n] (n a multiple of 16, shut-out entries -inf) of the hinge's similarity
// matrix, row j: its maximum and the first column reaching it (-1 when all are shut out), and
// the running column maxima cb (first row by strict >) updated with it. AVX-512 for float.
template <class T>
std::pair<T, int32_t> sweep_row(const T* w, int64_t n, int32_t j, T* cb, int32_t* ca) {
  const T ninf = -std::numeric_limits<T>::infinity();
#if defined(__AVX512F__)
  if constexpr (std::is_same_v<T, float>) {
    __m512 vb = _mm512_set1_ps(ninf);
    __m512i va = _mm512_set1_epi32(-1), idx = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    const __m512i step = _mm512_set1_epi32(16), vj = _mm512_set1_epi32(j);
    for (int64_t i = 0; i < n; i += 16, idx = _mm512_add_epi32(idx, step)) {
      const __m512 v = _mm512_loadu_ps(w + i);
      const __mmask16 r = _mm512_cmp_ps_mask(v, vb, _CMP_GT_OQ);
      vb = _mm512_mask_mov_ps(vb, r, v);
      va = _mm512_mask_mov_epi32(va, r, idx);
      const __m512 c = _mm512_loadu_ps(cb + i);
      const __mmask16 u = _mm512_cmp_ps_mask(v, c, _CMP_GT_OQ);
      _mm512_mask_storeu_ps(cb + i, u, v);
      _mm512_mask_storeu_epi32(ca + i, u, vj);
    }
    alignas(64) float lb[16];
    alignas(64) int32_t la[16];
    _mm512_store_ps(lb, vb);
    _mm512_store_si512(reinterpret_cast<__m512i*>(la), va);
    float best = ninf;
    int32_t at = -1;
    for (int l = 0; l < 16; ++l)
      if (la[l] >= 0 && (lb[l] > best || (lb[l] == best && la[l] < at))) best = lb[l], at = la[l];
    return {best, at};
  }
#endif
  T best = ninf;
  int32_t at = -1;
  for (int64_t i = 0; i < n; ++i) {
    if (w[i] > best) best = w[i], at = static_cast<int32_t>(i);
    if (w[i] > cb[i]) cb[i] = w[i], ca[i] = j;
  }
  return {best, at};
}

// A zero that keeps the graph connected (backward through it gives zero gradients).
template <class T> VarT<T> zero_like(const VarT<T>& x) { return ag::scale(ag::sum(x), T(0)); }

}  // namespace

template <class T> TensorT<T> event_cell_mask(const TensorT<T>& pm) {
  if (pm.ndim() != 4 || pm.shape()[1] != 1 || pm.shape()[2] % 8 || pm.shape()[3] % 8)
    fail("event_cell_mask", "pixel mask must be [B,1,H,W] with H, W multiples of 8, got ", shape_str(pm.shape()));
  const int64_t B = pm.shape()[0], H = pm.shape()[2], W = pm.shape()[3], Hc = H / 8, Wc = W / 8;
  TensorT<T> m({B, 1, Hc, Wc});
  for (int64_t b = 0; b < B; ++b)
    for (int64_t y = 0; y < H; ++y)
      for (int64_t x = 0; x < W; ++x)
        if (pm[(b * H + y) * W + x] > 0) m[(b * Hc + y / 8) * Wc + x / 8] = T(1);
  return m;
}

template <class T> VarT<T> latent_l2_loss(const VarT<T>& s, const TensorT<T>& t, const TensorT<T>& m) {
  check_cells("latent_l2_loss", s.shape(), m);
  if (t.shape() != s.shape()) fail("latent_l2_loss", "student ", shape_str(s.shape()), " vs teacher ", shape_str(t.shape()));
  const int64_t B = s.shape()[0], C = s.shape()[1], P = s.shape()[2] * s.shape()[3];
  const double n = mask_sum(m);
  if (n == 0) return zero_like(s);
  TensorT<T> w(s.shape());  // the mask over channels, with the mean's 1 / (cells x C)
  for (int64_t b = 0; b < B; ++b)
    for (int64_t c = 0; c < C; ++c)
      for (int64_t p = 0; p < P; ++p) w[(b * C + c) * P + p] = static_cast<T>(m[b * P + p] / (n * static_cast<double>(C)));
  return ag::masked_sum(ag::square(ag::sub(s, ag::constant(t))), w);
}

template <class T>
VarT<T> score_kl_loss(const VarT<T>& zs, const TensorT<T>& zt, const TensorT<T>& m, double tau) {
  check_cells("score_kl_loss", zs.shape(), m);
  if (zt.shape() != zs.shape()) fail("score_kl_loss", "student ", shape_str(zs.shape()), " vs teacher ", shape_str(zt.shape()));
  if (!(tau > 0)) fail("score_kl_loss", "temperature ", tau, " must be > 0");
  const int64_t B = zs.shape()[0], C = zs.shape()[1], P = zs.shape()[2] * zs.shape()[3];
  const double n = std::max(1.0, mask_sum(m));
  TensorT<T> w(zs.shape());  // p_t * m / n
  // sum_cells m sum_c p log p: the teacher's entropy term, a constant. Images in parallel, each
  // its own partial, summed in image order (the same bits at any thread count).
  std::vector<double> part(static_cast<size_t>(B), 0.0);
  parallel_for(0, B, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b)
      for (int64_t p = 0; p < P; ++p) {
        const double mk = m[b * P + p];
        if (mk == 0) continue;
        double mx = -INFINITY;
        for (int64_t c = 0; c < C; ++c) mx = std::max(mx, static_cast<double>(zt[(b * C + c) * P + p]) / tau);
        double se = 0;
        for (int64_t c = 0; c < C; ++c) se += std::exp(static_cast<double>(zt[(b * C + c) * P + p]) / tau - mx);
        const double lse = mx + std::log(se);
        for (int64_t c = 0; c < C; ++c) {
          const double lp = static_cast<double>(zt[(b * C + c) * P + p]) / tau - lse, pr = std::exp(lp);
          w[(b * C + c) * P + p] = static_cast<T>(pr * mk / n);
          part[static_cast<size_t>(b)] += mk * pr * lp;
        }
      }
  });
  double plogp = 0;
  for (double v : part) plogp += v;
  const VarT<T> logq = ag::log_softmax_channels(tau == 1.0 ? zs : ag::scale(zs, static_cast<T>(1.0 / tau)));
  const T t2 = static_cast<T>(tau * tau);
  return ag::add_scalar(ag::scale(ag::masked_sum(logq, w), -t2), static_cast<T>(tau * tau * plogp / n));
}

// One op, forward and backward side by side. Per image: S = d^T t [P, P] (one GEMM: every
// pair's similarity, as the hardest-negative search needs them all), the positives on its
// diagonal, and per masked cell the hardest negative among the masked cells beyond the radius,
// found by vector scans of S's rows (no strided column walks). The gradient reaches only the
// entries the loss used (two per cell at most), so the backward adds t's columns into d's
// gradient where they are used, instead of a dense [P, P] gradient through the GEMM's adjoint.
template <class T>
VarT<T> descriptor_hinge_loss(const VarT<T>& ds, const TensorT<T>& dt, const TensorT<T>& m, double margin, int radius) {
  check_cells("descriptor_hinge_loss", ds.shape(), m);
  if (dt.shape() != ds.shape())
    fail("descriptor_hinge_loss", "student ", shape_str(ds.shape()), " vs teacher ", shape_str(dt.shape()));
  if (radius < 0) fail("descriptor_hinge_loss", "radius ", radius, " must be >= 0");
  const Shape shape = ds.shape();
  const int64_t B = shape[0], D = shape[1], Hc = shape[2], Wc = shape[3], P = Hc * Wc;
  const double n = mask_sum(m);
  if (n == 0) return zero_like(ds);
  struct Term {
    int32_t row, col;  // S[row, col] = d_row . t_col, with dL/dS = sign / n
    T sign;
  };
  std::vector<std::vector<Term>> terms(static_cast<size_t>(B));
  const TensorT<T>& dv = ds.value();
  const T ninf = -std::numeric_limits<T>::infinity();
  TensorT<T> S = TensorT<T>::empty({P, P});
  // Rows padded to Pp (16 lanes) with shut-out entries for sweep_row.
  const int64_t Pp = (P + 15) / 16 * 16;
  std::vector<T> open(static_cast<size_t>(Pp), ninf), row(static_cast<size_t>(Pp)), colbest(static_cast<size_t>(Pp));
  std::vector<int32_t> colarg(static_cast<size_t>(Pp));
  double loss = 0;
  for (int64_t b = 0; b < B; ++b) {
    std::vector<int32_t> cells;
    for (int64_t p = 0; p < P; ++p) {
      const bool on = m[b * P + p] > 0;
      open[static_cast<size_t>(p)] = on ? T(0) : ninf;  // added to a row: only masked cells compete
      if (on) cells.push_back(static_cast<int32_t>(p));
    }
    if (cells.empty()) continue;
    gemm(Trans::kYes, Trans::kNo, P, P, D, T(1), dv.data() + b * D * P, P, dt.data() + b * D * P, P, T(0), S.data(), P);
    // Row c of S over masked columns, with the cells within the radius of cell c shut out.
    auto masked_row = [&](int64_t c) {
      const T* s = S.data() + c * P;
      T* w = row.data();
      const T* o = open.data();
      for (int64_t j = 0; j < P; ++j) w[j] = s[j] + o[j];
      for (int64_t j = P; j < Pp; ++j) w[j] = ninf;
      const int64_t cy = c / Wc, cx = c % Wc, x0 = std::max<int64_t>(0, cx - radius), x1 = std::min(Wc - 1, cx + radius);
      for (int64_t y = std::max<int64_t>(0, cy - radius); y <= std::min(Hc - 1, cy + radius); ++y)
        std::fill(row.begin() + y * Wc + x0, row.begin() + y * Wc + x1 + 1, ninf);
    };
    // One sweep over the masked cells' rows (their shut-out masks are the same for both
    // directions). Student j against teacher i: row j's maximum and the first i reaching it.
    // Teacher i against student j: column i's running maximum, rows in ascending j, so a strict
    // > keeps the first j.
    std::fill(colbest.begin(), colbest.end(), ninf);
    std::fill(colarg.begin(), colarg.end(), -1);
    std::vector<std::pair<T, int32_t>> rowbest(cells.size());
    for (size_t q = 0; q < cells.size(); ++q) {
      const int32_t j = cells[q];
      masked_row(j);
      rowbest[q] = sweep_row(row.data(), Pp, j, colbest.data(), colarg.data());
    }
    std::vector<Term>& tb = terms[static_cast<size_t>(b)];
    for (size_t q = 0; q < cells.size(); ++q) {
      const int32_t i = cells[q];
      loss += 1.0 - static_cast<double>(S[int64_t{i} * P + i]);
      tb.push_back({i, i, T(-1)});
      // The first of the two in the order j ascending, S[i, j] before S[j, i]: the row's entry
      // unless the column's is larger or reached at a smaller j.
      const auto [rb, rj] = rowbest[q];
      const T cb = colbest[static_cast<size_t>(i)];
      const int32_t cj = colarg[static_cast<size_t>(i)];
      if (rj < 0 && cj < 0) continue;  // no negative beyond the radius
      const bool use_row = cj < 0 || (rj >= 0 && (rb > cb || (rb == cb && rj <= cj)));
      const int32_t r = use_row ? i : cj, c = use_row ? rj : i;
      const double h = static_cast<double>(S[int64_t{r} * P + c]) - margin;
      if (h > 0) {
        loss += h;
        tb.push_back({r, c, T(1)});
      }
    }
  }
  TensorT<T> value({1});
  value[0] = static_cast<T>(loss / n);
  return ag::record<T>("descriptor_hinge", std::move(value), {ds}, [terms = std::move(terms), dt, shape, n](ag::Node<T>& nd) {
    ag::Node<T>& p = *nd.parents[0];
    if (!p.requires_grad) return;
    ag::widen_bf16_grad(p);
    if (!p.grad.defined()) p.grad = TensorT<T>(shape);
    const int64_t D = shape[1], P = shape[2] * shape[3];
    const T g = static_cast<T>(static_cast<double>(nd.grad[0]) / n);
    T* gd = p.grad.data();
    const T* td = dt.data();
    // Rows (image, channel) are independent: each adds its image's terms in order.
    parallel_for(0, shape[0] * D, 16, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) {
        T* gr = gd + r * P;
        const T* tr = td + r * P;
        for (const Term& u : terms[static_cast<size_t>(r / D)]) gr[u.row] += u.sign * g * tr[u.col];
      }
    });
  });
}

namespace {
template <class T> void check_pixels(const char* op, const Shape& s, const TensorT<T>& m) {
  if (s.size() != 4 || m.ndim() != 4 || m.shape()[0] != s[0] || m.shape()[1] != 1 || m.shape()[2] != 8 * s[2] ||
      m.shape()[3] != 8 * s[3])
    fail(op, "map ", shape_str(s), " and pixel mask ", shape_str(m.shape()), " disagree (expected [B,1,8Hc,8Wc])");
}
// The full-resolution score map [B,1,8Hc,8Wc] of logits [B,65,Hc,Wc].
template <class T> VarT<T> full_scores(const VarT<T>& z) {
  return ag::depth_to_space(ag::slice(ag::softmax_channels(z), 1, 0, 64), 8);
}
}  // namespace

template <class T>
VarT<T> score_mse_loss(const VarT<T>& zs, const TensorT<T>& zt, const TensorT<T>& pm) {
  if (zt.shape() != zs.shape()) fail("score_mse_loss", "student ", shape_str(zs.shape()), " vs teacher ", shape_str(zt.shape()));
  check_pixels("score_mse_loss", zs.shape(), pm);
  if (mask_sum(pm) == 0) return zero_like(zs);
  const TensorT<T> st = full_scores(ag::constant(zt)).value();
  return ag::masked_mean(ag::square(ag::sub(full_scores(zs), ag::constant(st))), pm);
}

template <class T>
VarT<T> descriptor_mae_loss(const VarT<T>& ds, const TensorT<T>& dt, const TensorT<T>& pm, int64_t max_pixels) {
  if (dt.shape() != ds.shape()) fail("descriptor_mae_loss", "student ", shape_str(ds.shape()), " vs teacher ", shape_str(dt.shape()));
  check_pixels("descriptor_mae_loss", ds.shape(), pm);
  const int64_t B = ds.shape()[0], D = ds.shape()[1], Hc = ds.shape()[2], Wc = ds.shape()[3], H = 8 * Hc, W = 8 * Wc;
  VarT<T> total;
  int64_t count = 0;
  for (int64_t b = 0; b < B; ++b) {
    std::vector<int64_t> px;
    for (int64_t i = 0; i < H * W; ++i)
      if (pm[b * H * W + i] > 0) px.push_back(i);
    if (px.empty()) continue;
    const int64_t n = max_pixels > 0 ? std::min<int64_t>(max_pixels, static_cast<int64_t>(px.size()))
                                     : static_cast<int64_t>(px.size());
    TensorT<T> pts({n, 2});
    for (int64_t k = 0; k < n; ++k) {
      const int64_t i = px[static_cast<size_t>(k * static_cast<int64_t>(px.size()) / n)];
      // Output pixel centre x -> source (x + 0.5) / 8 - 0.5 in cell units, clamped at the edges.
      pts[2 * k] = static_cast<T>(std::clamp(((i % W) + 0.5) / 8 - 0.5, 0.0, static_cast<double>(Wc - 1)));
      pts[2 * k + 1] = static_cast<T>(std::clamp(((i / W) + 0.5) / 8 - 0.5, 0.0, static_cast<double>(Hc - 1)));
    }
    auto sample = [&](const VarT<T>& map, int64_t bi) {  // [n, D], each row L2-normalised
      const VarT<T> s = ag::bilinear_sample(ag::reshape(ag::slice(map, 0, bi, bi + 1), {D, Hc, Wc}), pts);
      return ag::reshape(ag::l2_normalize_channels(ag::reshape(s, {n, D, 1, 1})), {n, D});
    };
    TensorT<T> tb({1, D, Hc, Wc});
    std::copy(dt.data() + b * D * Hc * Wc, dt.data() + (b + 1) * D * Hc * Wc, tb.data());
    const VarT<T> lb = ag::sum(ag::abs(ag::sub(sample(ds, b), ag::constant(sample(ag::constant(tb), 0).value()))));
    total = count == 0 ? lb : ag::add(total, lb);
    count += n;
  }
  if (count == 0) return zero_like(ds);
  return ag::scale(total, static_cast<T>(1.0 / (static_cast<double>(count) * static_cast<double>(D))));
}

#define EVN_INST(T)                                                                                              \
  template TensorT<T> event_cell_mask<T>(const TensorT<T>&);                                                     \
  template VarT<T> latent_l2_loss<T>(const VarT<T>&, const TensorT<T>&, const TensorT<T>&);                      \
  template VarT<T> score_kl_loss<T>(const VarT<T>&, const TensorT<T>&, const TensorT<T>&, double);               \
  template VarT<T> descriptor_hinge_loss<T>(const VarT<T>&, const TensorT<T>&, const TensorT<T>&, double, int); \
  template VarT<T> score_mse_loss<T>(const VarT<T>&, const TensorT<T>&, const TensorT<T>&);                      \
  template VarT<T> descriptor_mae_loss<T>(const VarT<T>&, const TensorT<T>&, const TensorT<T>&, int64_t);
EVN_INST(float)
EVN_INST(double)
#undef EVN_INST

}  // namespace evn::train
