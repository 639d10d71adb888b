#include "nn/keypoints.h"

#include <algorithm>
#include <unordered_map>
#include <limits>
#include <numeric>

#include "autograd/ops.h"
#include "core/bilinear.h"
#include "core/depth_to_space.h"
#include "core/normalize.h"
#include "core/pad.h"
#include "core/parallel.h"
#include "core/softmax.h"

namespace evn::nn {

void KeypointOptions::check() const {
  if (nms_radius < 0 || nms_radius > 64 || border < 0)
    fail("keypoints", "invalid options nms_radius=", nms_radius, " border=", border);
}

Tensor score_map(const Tensor& logits) {
  check_ndim("score_map", "logits", logits, 3);
  if (logits.shape()[0] != 65) fail("score_map", "logits have ", logits.shape()[0], " channels, expected 65");
  const int64_t h = logits.shape()[1], w = logits.shape()[2];
  // Every value of these maps is written: uninitialised storage (a one-shot extract pays for
  // zeroing fresh pages once, not twice).
  Tensor x = logits.reshape({1, 65, h, w}), p = Tensor::empty({1, 65, h, w});
  softmax_channels_forward(x, p);
  const Tensor cells = p.reshape({65, h, w}).slice_batch(0, 64).reshape({1, 64, h, w});  // dustbin dropped
  Tensor y = Tensor::empty({1, 1, 8 * h, 8 * w});
  depth_to_space(cells, 8, y);
  return y.reshape({8 * h, 8 * w});
}

namespace {

// Separable max-pool of [H, W] with window 2r + 1, stride 1, padding r (padding never wins), into
// out; tmp holds the row pass. Each pass runs whole rows as elementwise maxima of shifted rows (the
// loops vectorise); max is exact, so any order gives the reference's values (scores hold no NaN).
void max_pool(const float* x, int64_t H, int64_t W, int r, float* tmp, float* out) {
  parallel_for(0, H, 16, [&](int64_t y0, int64_t y1) {
    for (int64_t y = y0; y < y1; ++y) {
      const float* a = x + y * W;
      float* t = tmp + y * W;
      for (int64_t c = 0; c < W; ++c) t[c] = a[std::max<int64_t>(0, c - r)];
      for (int64_t k = -r + 1; k <= r; ++k) {
        const int64_t c0 = std::max<int64_t>(0, -k), c1 = std::min<int64_t>(W, W - k);  // columns with c + k inside
        for (int64_t c = c0; c < c1; ++c) t[c] = std::max(t[c], a[c + k]);
      }
    }
  });
  parallel_for(0, H, 16, [&](int64_t y0, int64_t y1) {
    for (int64_t y = y0; y < y1; ++y) {
      const int64_t j0 = std::max<int64_t>(0, y - r), j1 = std::min<int64_t>(H - 1, y + r);
      float* o = out + y * W;
      std::copy_n(tmp + j0 * W, W, o);
      for (int64_t j = j0 + 1; j <= j1; ++j) {
        const float* t = tmp + j * W;
        for (int64_t c = 0; c < W; ++c) o[c] = std::max(o[c], t[c]);
      }
    }
  });
}

// Elementwise over n values, parallel.
template <class F>
void each(int64_t n, F f) {
  parallel_for(0, n, 1 << 14, [&](int64_t i0, int64_t i1) {
    for (int64_t i = i0; i < i1; ++i) f(i);
  });
}

}  // namespace

// LightGlue's simple_nms: the keypoints' mask (1/0, as float) grown over two suppression rounds.
Tensor simple_nms(const Tensor& st, int r) {
  check_ndim("simple_nms", "scores", st, 2);
  const int64_t H = st.shape()[0], W = st.shape()[1], n = st.numel();
  // Uninitialised storage, every value written before it is read.
  Tensor tmp = Tensor::empty({H, W}), pool = Tensor::empty({H, W}), mask = Tensor::empty({H, W}),
         supp = Tensor::empty({H, W}), out = Tensor::empty({H, W});
  const float* s = st.data();
  float *m = mask.data(), *p = pool.data(), *sp = supp.data(), *ss = out.data();  // out holds the suppressed scores until the end
  max_pool(s, H, W, r, tmp.data(), p);
  each(n, [&](int64_t i) { m[i] = s[i] == p[i] ? 1.f : 0.f; });
  for (int round = 0; round < 2; ++round) {
    max_pool(m, H, W, r, tmp.data(), sp);
    each(n, [&](int64_t i) { ss[i] = sp[i] > 0 ? 0.f : s[i]; });
    max_pool(ss, H, W, r, tmp.data(), p);
    each(n, [&](int64_t i) {
      if ((ss[i] == p[i]) && !(sp[i] > 0)) m[i] = 1.f;
    });
  }
  each(n, [&](int64_t i) { ss[i] = m[i] > 0 ? s[i] : 0.f; });
  return out;
}

Tensor simple_nms_reference(const Tensor& s, int r) {
  const int64_t H = s.shape()[0], W = s.shape()[1];
  auto pool = [&](const std::vector<float>& v, int64_t y, int64_t x) {
    float m = -std::numeric_limits<float>::infinity();
    for (int64_t j = std::max<int64_t>(0, y - r); j <= std::min<int64_t>(H - 1, y + r); ++j)
      for (int64_t i = std::max<int64_t>(0, x - r); i <= std::min<int64_t>(W - 1, x + r); ++i) m = std::max(m, v[j * W + i]);
    return m;
  };
  std::vector<float> sc(s.data(), s.data() + s.numel()), mf(sc.size()), ss(sc.size()), sup(sc.size());
  std::vector<bool> maxm(sc.size());
  for (int64_t y = 0; y < H; ++y)
    for (int64_t x = 0; x < W; ++x) maxm[y * W + x] = sc[y * W + x] == pool(sc, y, x);
  for (int round = 0; round < 2; ++round) {
    for (size_t i = 0; i < sc.size(); ++i) mf[i] = maxm[i];
    for (int64_t y = 0; y < H; ++y)
      for (int64_t x = 0; x < W; ++x) sup[y * W + x] = pool(mf, y, x) > 0;
    for (size_t i = 0; i < sc.size(); ++i) ss[i] = sup[i] ? 0.f : sc[i];
    for (int64_t y = 0; y < H; ++y)
      for (int64_t x = 0; x < W; ++x) {
        const size_t i = static_cast<size_t>(y * W + x);
        maxm[i] = maxm[i] || (ss[i] == pool(ss, y, x) && !sup[i]);
      }
  }
  Tensor out(s.shape());
  for (size_t i = 0; i < sc.size(); ++i) out[static_cast<int64_t>(i)] = maxm[i] ? sc[i] : 0.f;
  return out;
}

Tensor dilate3x3(const Tensor& m) {
  check_ndim("dilate3x3", "mask", m, 2);
  const int64_t H = m.shape()[0], W = m.shape()[1];
  Tensor out({H, W});
  for (int64_t y = 0; y < H; ++y)
    for (int64_t x = 0; x < W; ++x) {
      bool any = false;
      for (int64_t j = std::max<int64_t>(0, y - 1); j <= std::min<int64_t>(H - 1, y + 1) && !any; ++j)
        for (int64_t i = std::max<int64_t>(0, x - 1); i <= std::min<int64_t>(W - 1, x + 1); ++i) any |= m[j * W + i] > 0;
      out[y * W + x] = any ? 1.f : 0.f;
    }
  return out;
}

Keypoints detect(const Tensor& s, const KeypointOptions& o) {
  o.check();
  check_ndim("detect", "scores", s, 2);
  const int64_t H = s.shape()[0], W = s.shape()[1];
  const Tensor nms = simple_nms(s, o.nms_radius);
  std::vector<int64_t> idx;
  for (int64_t y = o.border; y < H - o.border; ++y)
    for (int64_t x = o.border; x < W - o.border; ++x)
      if (nms[y * W + x] > o.threshold && nms[y * W + x] > 0) idx.push_back(y * W + x);
  // Decreasing score, equal scores in raster order: a total order, so the first top_k of a
  // partial sort are the full sort's (tens of thousands of candidates, 1024 kept).
  const auto before = [&](int64_t a, int64_t b) { return nms[a] > nms[b] || (nms[a] == nms[b] && a < b); };
  if (o.top_k > 0 && static_cast<int64_t>(idx.size()) > o.top_k) {
    std::partial_sort(idx.begin(), idx.begin() + o.top_k, idx.end(), before);
    idx.resize(static_cast<size_t>(o.top_k));
  } else {
    std::sort(idx.begin(), idx.end(), before);
  }
  Keypoints k;
  const int64_t n = static_cast<int64_t>(idx.size());
  k.keypoints = Tensor({n, 2});
  k.scores = Tensor({n});
  for (int64_t i = 0; i < n; ++i) {
    k.keypoints[2 * i] = static_cast<float>(idx[static_cast<size_t>(i)] % W);
    k.keypoints[2 * i + 1] = static_cast<float>(idx[static_cast<size_t>(i)] / W);
    k.scores[i] = nms[idx[static_cast<size_t>(i)]];
  }
  return k;
}

Tensor sample_descriptors(const Tensor& desc, const Tensor& kp, double pad_left, double pad_top) {
  check_ndim("sample_descriptors", "descriptors", desc, 3);
  check_ndim("sample_descriptors", "keypoints", kp, 2);
  const int64_t D = desc.shape()[0], h = desc.shape()[1], w = desc.shape()[2], n = kp.shape()[0];
  Tensor pts({n, 2});
  for (int64_t i = 0; i < n; ++i) {  // LightGlue: u = (x - s/2 + 0.5) (w - 1) / (w s - s/2 - 0.5), s = 8
    pts[2 * i] = static_cast<float>((kp[2 * i] + pad_left - 3.5) * (w - 1) / (8.0 * w - 4.5));
    pts[2 * i + 1] = static_cast<float>((kp[2 * i + 1] + pad_top - 3.5) * (h - 1) / (8.0 * h - 4.5));
  }
  Tensor out({n, D});
  if (n == 0) return out;
  bilinear_sample(desc, pts, out);
  Tensor o4 = out.reshape({n, D, 1, 1}), y({n, D, 1, 1}), norm({n, 1, 1, 1});
  l2_normalize_channels_forward(o4, 1e-12, y, norm);
  return y.reshape({n, D});
}

namespace {

// Unpads a [C, Hp, Wp] full-resolution map to [C, H, W].
Tensor crop(const Tensor& x, const Padding& p, int64_t H, int64_t W) {
  const int64_t C = x.shape()[0], Wp = x.shape()[2];
  Tensor out = Tensor::empty({C, H, W});
  for (int64_t c = 0; c < C; ++c)
    for (int64_t y = 0; y < H; ++y)
      std::copy_n(x.data() + (c * x.shape()[1] + y + p.top) * Wp + p.left, W, out.data() + (c * H + y) * W);
  return out;
}

}  // namespace

Features finish_features(const Tensor& logits, const Tensor& raw_desc, const Padding& p, int64_t H, int64_t W,
                         const Tensor* mask, const KeypointOptions& o) {
  Features f;
  f.width = static_cast<int>(W);
  f.height = static_cast<int>(H);
  f.logits = logits.clone();  // the fast networks reuse their output buffers: no aliasing into the next run
  Tensor full = score_map(logits);
  f.score_map = crop(full.reshape({1, full.shape()[0], full.shape()[1]}), p, H, W).reshape({H, W});
  if (mask)
    for (int64_t i = 0; i < H * W; ++i) f.score_map[i] *= (*mask)[i] > 0 ? 1.f : 0.f;
  f.kp = detect(f.score_map, o);
  const int64_t D = raw_desc.shape()[0], h = raw_desc.shape()[1], w = raw_desc.shape()[2];
  Tensor d4 = raw_desc.reshape({1, D, h, w}), y = Tensor::empty({1, D, h, w}), norm = Tensor::empty({1, 1, h, w});
  l2_normalize_channels_forward(d4, 1e-12, y, norm);
  f.descriptor_map = y.reshape({D, h, w});
  // LightGlue samples the L2-normalised map, then normalises again.
  f.kp.descriptors =
      sample_descriptors(f.descriptor_map, f.kp.keypoints, static_cast<double>(p.left), static_cast<double>(p.top));
  return f;
}

Tensor pad_gray(const Tensor& gray, Padding* p) {
  const int64_t H = gray.shape()[0], W = gray.shape()[1];
  *p = pad_to_multiple(H, W, 8);
  Tensor x({1, 1, H + p->top + p->bottom, W + p->left + p->right});
  pad2d_forward(gray.reshape({1, 1, H, W}), *p, PadMode::kReplicate, x);
  return x;
}

Tensor pad_event_input(const Tensor& in, Padding* p) {
  const int64_t C = in.shape()[0], H = in.shape()[1], W = in.shape()[2];
  *p = pad_to_multiple(H, W, 8);
  const int64_t Hp = H + p->top + p->bottom, Wp = W + p->left + p->right;
  // Voxel bins replicate-padded, the mask channel zero-padded (METHOD A2).
  Tensor x({1, C, Hp, Wp});
  Tensor bins({1, C - 1, Hp, Wp}), mk({1, 1, Hp, Wp});
  pad2d_forward(in.slice_batch(0, C - 1).reshape({1, C - 1, H, W}), *p, PadMode::kReplicate, bins);
  pad2d_forward(in.slice_batch(C - 1, C).reshape({1, 1, H, W}), *p, PadMode::kZero, mk);
  std::copy_n(bins.data(), bins.numel(), x.data());
  std::copy_n(mk.data(), mk.numel(), x.data() + bins.numel());
  return x;
}

Features extract_superpoint(SuperPoint& net, const Tensor& gray, const KeypointOptions& o) {
  check_ndim("extract_superpoint", "image", gray, 2);
  const int64_t H = gray.shape()[0], W = gray.shape()[1];
  Padding p;
  const Tensor x = pad_gray(gray, &p);
  ag::NoGradGuard ng;
  net.eval();
  const SuperPointOutput out = net.forward_all(ag::constant(x));
  const Tensor& lg = out.logits.value();
  const Tensor& ds = out.descriptors.value();
  return finish_features(lg.reshape({lg.shape()[1], lg.shape()[2], lg.shape()[3]}),
                ds.reshape({ds.shape()[1], ds.shape()[2], ds.shape()[3]}), p, H, W, nullptr, o);
}

Features extract_events(EventBranch& net, const Tensor& in, const KeypointOptions& o) {
  check_ndim("extract_events", "input", in, 3);
  const int64_t C = in.shape()[0], H = in.shape()[1], W = in.shape()[2];
  if (C != net.options().in_channels)
    fail("extract_events", "input has ", C, " channels, the event branch expects ", net.options().in_channels);
  Padding p;
  const Tensor x = pad_event_input(in, &p);
  ag::NoGradGuard ng;
  net.eval();
  const EventBranchOutput out = net.forward_all(ag::constant(x));
  const Tensor mask = dilate3x3(in.slice_batch(C - 1, C).reshape({H, W}));
  const Tensor& lg = out.logits.value();
  const Tensor& ds = out.descriptors.value();
  return finish_features(lg.reshape({lg.shape()[1], lg.shape()[2], lg.shape()[3]}),
                ds.reshape({ds.shape()[1], ds.shape()[2], ds.shape()[3]}), p, H, W, &mask, o);
}

FeatureAgreement feature_agreement(const Features& ref, const Features& test, double radius) {
  const Tensor& a = ref.kp.keypoints;
  const Tensor& b = test.kp.keypoints;
  FeatureAgreement r;
  r.ref_keypoints = a.defined() ? a.dim(0) : 0;
  r.test_keypoints = b.defined() ? b.dim(0) : 0;
  if (r.ref_keypoints == 0) return r;
  // Bucket the test keypoints by integer pixel: candidates within radius lie in nearby buckets.
  std::unordered_map<int64_t, std::vector<int64_t>> grid;
  const int64_t span = static_cast<int64_t>(std::ceil(radius));
  auto key = [](int64_t x, int64_t y) { return (y << 32) ^ (x & 0xffffffff); };
  for (int64_t j = 0; j < r.test_keypoints; ++j)
    grid[key(std::llround(b[2 * j]), std::llround(b[2 * j + 1]))].push_back(j);
  const int64_t D = ref.kp.descriptors.defined() ? ref.kp.descriptors.dim(1) : 0;
  double cos_sum = 0, cos_min = 1;
  for (int64_t i = 0; i < r.ref_keypoints; ++i) {
    const double x = a[2 * i], y = a[2 * i + 1];
    int64_t best = -1;
    double bd = radius * radius;
    for (int64_t dy = -span; dy <= span; ++dy)
      for (int64_t dx = -span; dx <= span; ++dx) {
        auto it = grid.find(key(std::llround(x) + dx, std::llround(y) + dy));
        if (it == grid.end()) continue;
        for (int64_t j : it->second) {
          const double d = (b[2 * j] - x) * (b[2 * j] - x) + (b[2 * j + 1] - y) * (b[2 * j + 1] - y);
          if (d <= bd && (best < 0 || d < bd || j < best)) bd = d, best = j;
        }
      }
    if (best < 0) continue;
    ++r.matched;
    double c = 0;
    for (int64_t k = 0; k < D; ++k) c += double(ref.kp.descriptors[i * D + k]) * test.kp.descriptors[best * D + k];
    cos_sum += c;
    cos_min = std::min(cos_min, c);
  }
  r.share_within_radius = static_cast<double>(r.matched) / static_cast<double>(r.ref_keypoints);
  r.descriptor_cosine_mean = r.matched ? cos_sum / static_cast<double>(r.matched) : 0;
  r.descriptor_cosine_min = r.matched ? cos_min : 0;
  return r;
}

}  // namespace evn::nn
