#include "nn/inference.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <thread>

#include "core/parallel.h"
#include "core/safetensors.h"

namespace evn::nn {

namespace {

// Conv (+ReLU) followed by an eval-mode BN: the BN as the fused post-ReLU affine.
InferenceConv conv_relu_bn(const SafeTensors& st, const std::string& conv, const std::string& bn, double eps,
                           Precision prec) {
  const Tensor g = st.get(bn + ".weight"), b = st.get(bn + ".bias"), m = st.get(bn + ".running_mean"),
               v = st.get(bn + ".running_var");
  ConvEpilogue ep;
  ep.relu = true;
  for (int64_t c = 0; c < g.numel(); ++c) {
    const double s = g[c] / std::sqrt(static_cast<double>(v[c]) + eps);
    ep.scale.push_back(static_cast<float>(s));
    ep.shift.push_back(static_cast<float>(b[c] - m[c] * s));
  }
  return InferenceConv(st.get(conv + ".weight"), st.get(conv + ".bias"), ep, prec);
}

// 1x1 conv followed by BN, no activation: folded into the weights, W' = s W, b' = s b + t.
InferenceConv conv_bn_folded(const SafeTensors& st, const std::string& conv, const std::string& bn, double eps,
                             Precision prec) {
  Tensor w = st.get(conv + ".weight"), bias = st.get(conv + ".bias");
  const Tensor g = st.get(bn + ".weight"), b = st.get(bn + ".bias"), m = st.get(bn + ".running_mean"),
               v = st.get(bn + ".running_var");
  const int64_t M = w.dim(0), K = w.numel() / M;
  for (int64_t o = 0; o < M; ++o) {
    const double s = g[o] / std::sqrt(static_cast<double>(v[o]) + eps);
    for (int64_t k = 0; k < K; ++k) w[o * K + k] = static_cast<float>(w[o * K + k] * s);
    bias[o] = static_cast<float>(bias[o] * s + b[o] - m[o] * s);
  }
  return InferenceConv(w, bias, {}, prec);
}

// 2x2 max-pool, stride 2, of [C, H, W].
void maxpool(const float* x, int64_t C, int64_t H, int64_t W, float* y) {
  const int64_t h = H / 2, w = W / 2;
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c)
      for (int64_t i = 0; i < h; ++i) {
        const float* r0 = x + (c * H + 2 * i) * W;
        const float* r1 = r0 + W;
        float* o = y + (c * h + i) * w;
        for (int64_t j = 0; j < w; ++j) o[j] = std::max(std::max(r0[2 * j], r0[2 * j + 1]), std::max(r1[2 * j], r1[2 * j + 1]));
      }
  });
}

// The region where a layer's input may differ from the 2-periodic pattern it has elsewhere:
// pattern[c * 4 + 2 * (y % 2) + x % 2]. The input's is a constant (zero); direct layers keep a
// constant constant, a Winograd layer's 2x2 tiles make it 2-periodic (each tile position rounds
// its own way), and the max-pool folds it back to a constant.
// A sparse layer writes its output only where it computes (dirty): the pattern is filled in
// later, and only where a consumer reads (fill_clean), since filling whole full-resolution maps
// was 6% of a 5%-density run, most of it never read.
struct Region {
  std::vector<uint8_t> dirty;   // [H * W]
  std::vector<float> pattern;   // [C * 4]
  bool dense = false;           // every pixel computed
  bool complete = true;         // the map holds the pattern at its clean pixels too (the network input)
};

// 3x3 dilation, separable (rows then columns); with mark_border the outermost ring is set too.
std::vector<uint8_t> dilate1(const std::vector<uint8_t>& d, int64_t H, int64_t W, bool mark_border) {
  std::vector<uint8_t> h(d.size()), o(d.size());
  for (int64_t y = 0; y < H; ++y) {
    const uint8_t* r = d.data() + y * W;
    uint8_t* t = h.data() + y * W;
    for (int64_t x = 0; x < W; ++x) t[x] = r[x] | (x > 0 ? r[x - 1] : 0) | (x + 1 < W ? r[x + 1] : 0);
  }
  for (int64_t y = 0; y < H; ++y) {
    const uint8_t* up = h.data() + std::max<int64_t>(0, y - 1) * W;
    const uint8_t* mid = h.data() + y * W;
    const uint8_t* dn = h.data() + std::min(H - 1, y + 1) * W;
    uint8_t* t = o.data() + y * W;
    for (int64_t x = 0; x < W; ++x) t[x] = up[x] | mid[x] | dn[x];
  }
  if (mark_border) {
    std::fill(o.begin(), o.begin() + W, 1);
    std::fill(o.end() - W, o.end(), 1);
    for (int64_t y = 0; y < H; ++y) o[static_cast<size_t>(y * W)] = o[static_cast<size_t>(y * W + W - 1)] = 1;
  }
  return o;
}

// Winograd tiles whose 4x4 input patch (rows 2ty-1 .. 2ty+2, columns likewise) holds a dirty pixel,
// or, where the pattern is not zero, reaches past the border into the zero padding.
std::vector<int32_t> dirty_tiles(const std::vector<uint8_t>& d, int64_t H, int64_t W, bool mark_border) {
  const int64_t TH = (H + 1) / 2, TW = (W + 1) / 2;
  std::vector<uint8_t> rows(static_cast<size_t>(H * TW));  // per input row: any dirty column of the tile's patch
  for (int64_t y = 0; y < H; ++y)
    for (int64_t tx = 0; tx < TW; ++tx) {
      uint8_t v = 0;
      for (int64_t x = std::max<int64_t>(0, 2 * tx - 1); x <= std::min(W - 1, 2 * tx + 2); ++x) v |= d[static_cast<size_t>(y * W + x)];
      rows[static_cast<size_t>(y * TW + tx)] = v;
    }
  std::vector<int32_t> tiles;
  for (int64_t ty = 0; ty < TH; ++ty)
    for (int64_t tx = 0; tx < TW; ++tx) {
      uint8_t v = mark_border && (ty == 0 || tx == 0 || 2 * ty + 2 >= H || 2 * tx + 2 >= W);
      for (int64_t y = std::max<int64_t>(0, 2 * ty - 1); !v && y <= std::min(H - 1, 2 * ty + 2); ++y) v |= rows[static_cast<size_t>(y * TW + tx)];
      if (v) tiles.push_back(static_cast<int32_t>(ty * TW + tx));
    }
  return tiles;
}

struct Run {
  int32_t y, x0, n;
};
// The pixels p of an H x W map where on(p) holds, as row runs.
template <class F>
std::vector<Run> row_runs(int64_t H, int64_t W, F&& on) {
  std::vector<Run> runs;
  for (int64_t y = 0; y < H; ++y)
    for (int64_t x = 0; x < W;) {
      if (!on(y * W + x)) {
        ++x;
        continue;
      }
      const int64_t x0 = x;
      while (x < W && on(y * W + x)) ++x;
      runs.push_back({static_cast<int32_t>(y), static_cast<int32_t>(x0), static_cast<int32_t>(x - x0)});
    }
  return runs;
}

// The pattern at the clean pixels of r in need (all of them when need is null) of the map y
// [C, H, W]: what a consumer is about to read there. Each channel's even and odd rows are built
// once and copied in runs (contiguous vector stores).
void fill_clean(const Region& r, const std::vector<uint8_t>* need, int64_t H, int64_t W, float* y) {
  if (r.complete || r.dense) return;
  const std::vector<Run> runs = row_runs(H, W, [&](int64_t p) {
    return !r.dirty[static_cast<size_t>(p)] && (!need || (*need)[static_cast<size_t>(p)]);
  });
  if (runs.empty()) return;
  const std::vector<float>& q = r.pattern;
  parallel_for(0, static_cast<int64_t>(q.size() / 4), 4, [&](int64_t m0, int64_t m1) {
    std::vector<float> rows(static_cast<size_t>(2 * W));
    for (int64_t m = m0; m < m1; ++m) {
      for (int64_t e = 0; e < 2; ++e)
        for (int64_t x = 0; x < W; ++x) rows[static_cast<size_t>(e * W + x)] = q[static_cast<size_t>(4 * m + 2 * e + x % 2)];
      for (const Run& u : runs)
        std::memcpy(y + (m * H + u.y) * W + u.x0, rows.data() + (u.y % 2) * W + u.x0, static_cast<size_t>(u.n) * sizeof(float));
    }
  });
}

// What a Winograd layer's listed tiles read: the 4x4 input patch of each (rows 2ty-1 .. 2ty+2,
// columns likewise, inside the map).
std::vector<uint8_t> tile_patches(const std::vector<int32_t>& tiles, int64_t H, int64_t W) {
  std::vector<uint8_t> need(static_cast<size_t>(H * W), 0);
  const int64_t TW = (W + 1) / 2;
  for (int32_t t : tiles) {
    const int64_t ty = t / TW, tx = t % TW, x0 = std::max<int64_t>(0, 2 * tx - 1), x1 = std::min(W - 1, 2 * tx + 2);
    for (int64_t y = std::max<int64_t>(0, 2 * ty - 1); y <= std::min(H - 1, 2 * ty + 2); ++y)
      std::fill(need.begin() + y * W + x0, need.begin() + y * W + x1 + 1, 1);
  }
  return need;
}

// Above this fraction of reached pixels the dense kernel is faster (measured at 264x352).
constexpr double kSparseMaxFraction = 0.7;

// Each pooled pixel covers all four positions of the pattern: the max in maxpool's order.
void fold_pattern(std::vector<float>& pattern) {
  for (size_t c = 0; c < pattern.size(); c += 4) {
    const float* p = &pattern[c];
    const float v = std::max(std::max(p[0], p[1]), std::max(p[2], p[3]));
    std::fill_n(&pattern[c], 4, v);
  }
}

// channel_offsets of the map x [C, H, W] as the region describes it: where it is neither dense nor
// complete, the clean pixels count with the pattern's values (their memory is not filled). The
// sums are exact, so the dense path's offsets come out bit for bit.
std::vector<float> region_offsets(const float* x, int64_t C, int64_t H, int64_t W, const Region& r) {
  if (r.dense || r.complete) return channel_offsets(x, C, H, W);
  return channel_offsets(x, C, H, W, r.dirty.data(), r.pattern.data());
}

// One backbone conv in sparse or dense mode; updates the region for the next layer. x_fill is x
// where the conv may fill the pattern into its input first (null when x is complete: the
// network's input). pool2: a 2x2 max-pool follows; a Winograd layer fuses it (y [M, H/2, W/2],
// the region pooled too) and returns true, any other layer returns false and leaves it to pool().
// dense_cv (optional, the same layer on another Winograd form): what the dense kernel runs.
bool run_conv(InferenceConv& cv, const float* x, float* x_fill, int64_t H, int64_t W, float* y, Region& r,
              double* fraction, bool pool2, const InferenceConv* dense_cv = nullptr, bool centred = false) {
  const int64_t P = H * W;
  pool2 = pool2 && cv.uses_winograd();
  if (centred && cv.takes_input_offsets()) cv.set_input_offsets(region_offsets(x, cv.in_channels(), H, W, r).data());
  if (!r.dense) {
    if (!r.complete && !x_fill) fail("FastEventBranch", "an incomplete input map without a buffer to fill");
    bool nonzero = false;
    for (float c : r.pattern) nonzero |= c != 0;
    if (cv.uses_winograd()) {
      const std::vector<int32_t> tiles = dirty_tiles(r.dirty, H, W, nonzero);
      const double T = static_cast<double>(((H + 1) / 2) * ((W + 1) / 2)), f = static_cast<double>(tiles.size()) / T;
      if (f <= kSparseMaxFraction) {
        if (!r.complete) {
          const std::vector<uint8_t> need = tile_patches(tiles, H, W);
          fill_clean(r, &need, H, W, x_fill);
        }
        r.pattern = cv.pattern_response(r.pattern);
        cv.forward_tiles(x, H, W, tiles, y, pool2);
        // Every output of a computed tile may differ from the pattern (a tile rounds as a whole);
        // pooled, each tile is one pixel (W even: tile t is pooled pixel t).
        const int64_t TW = (W + 1) / 2;
        if (pool2) {
          r.dirty.assign(static_cast<size_t>(P / 4), 0);
          for (int32_t t : tiles) r.dirty[static_cast<size_t>(t)] = 1;
          fold_pattern(r.pattern);
        } else {
          std::fill(r.dirty.begin(), r.dirty.end(), 0);
          for (int32_t t : tiles)
            for (int64_t a = 0; a < 2; ++a)
              for (int64_t b = 0; b < 2; ++b) {
                const int64_t oy = 2 * (t / TW) + a, ox = 2 * (t % TW) + b;
                if (oy < H && ox < W) r.dirty[static_cast<size_t>(oy * W + ox)] = 1;
              }
        }
        r.complete = false;
        if (fraction) *fraction = f;
        return pool2;
      }
    } else {
      std::vector<uint8_t> d = dilate1(r.dirty, H, W, nonzero);
      std::vector<int32_t> pix;
      for (int64_t p = 0; p < P; ++p)
        if (d[static_cast<size_t>(p)]) pix.push_back(static_cast<int32_t>(p));
      if (static_cast<double>(pix.size()) <= kSparseMaxFraction * static_cast<double>(P)) {
        if (!r.complete) {  // the listed pixels read their 3x3 neighbourhoods
          const std::vector<uint8_t> need = dilate1(d, H, W, false);
          fill_clean(r, &need, H, W, x_fill);
        }
        const std::vector<float> q = cv.pattern_response(r.pattern);
        cv.forward_pixels(x, H, W, pix, y);
        r.dirty = std::move(d);
        r.pattern = q;
        r.complete = false;
        if (fraction) *fraction = static_cast<double>(pix.size()) / static_cast<double>(P);
        return false;
      }
    }
    fill_clean(r, nullptr, H, W, x_fill);  // the dense kernel reads every pixel
    r.dense = true;
  }
  const InferenceConv& d = dense_cv ? *dense_cv : cv;
  if (pool2) d.forward_pooled(x, H, W, y);
  else d.forward(x, H, W, y);
  if (fraction) *fraction = 1.0;
  return pool2;
}

// The 2x2 max-pool of x [C, H, W] in either mode into y [C, H/2, W/2], and the region after it.
// Sparse: only the pooled pixels whose block holds a dirty pixel are computed (their blocks'
// clean pixels filled first); every other one is the pattern's max, filled where read later.
void pool(float* x, int64_t C, int64_t H, int64_t W, float* y, Region& r) {
  if (r.dense) {
    maxpool(x, C, H, W, y);
    return;
  }
  const int64_t h = H / 2, w = W / 2;
  std::vector<uint8_t> o(static_cast<size_t>(h * w)), need(static_cast<size_t>(H * W), 0);
  for (int64_t i = 0; i < h; ++i)
    for (int64_t j = 0; j < w; ++j) {
      const size_t a = static_cast<size_t>(2 * i * W + 2 * j), b = a + static_cast<size_t>(W);
      const uint8_t v = r.dirty[a] | r.dirty[a + 1] | r.dirty[b] | r.dirty[b + 1];
      o[static_cast<size_t>(i * w + j)] = v;
      need[a] = need[a + 1] = need[b] = need[b + 1] = v;
    }
  fill_clean(r, &need, H, W, x);
  const std::vector<Run> runs = row_runs(h, w, [&](int64_t p) { return o[static_cast<size_t>(p)] != 0; });  // computed
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c)
      for (const Run& u : runs) {
        const float* r0 = x + (c * H + 2 * u.y) * W;
        const float* r1 = r0 + W;
        float* out = y + (c * h + u.y) * w;
        for (int64_t j = u.x0; j < u.x0 + u.n; ++j)
          out[j] = std::max(std::max(r0[2 * j], r0[2 * j + 1]), std::max(r1[2 * j], r1[2 * j + 1]));
      }
  });
  r.dirty = std::move(o);
  r.complete = false;
  fold_pattern(r.pattern);
}

// Reused activation buffers: uninitialised block-cache storage (huge pages, no zero fill; every
// element is written before it is read).
void ensure(Tensor& v, size_t n) {
  if (static_cast<size_t>(v.numel()) < n) v = Tensor::empty({static_cast<int64_t>(n)});
}

void copy_out(Tensor& t, const float* src, int64_t C, int64_t h, int64_t w) {
  if (t.shape() != Shape{C, h, w}) t = Tensor::empty({C, h, w});
  std::copy_n(src, C * h * w, t.data());
}

}  // namespace

namespace {
// bf16 keeps in fp32 what decides which keypoints win the top-k ranking: the two full-resolution
// layers (Winograd where the layer has it) and the detector head. All in bf16, 1.7% of SuperPoint's
// top-1024 keypoints on graf3 moved by more than 1 px (98.3% agreement) and 1.4% of the pretrained
// event branch's (20% events, 264x352); with these in fp32 0.3% each (99.7%). conv1b's fp32
// Winograd is as fast as its bf16 GEMM was, and the head runs at 1/8 resolution. The backbone's
// deeper layers and the descriptor head run bf16 (SuperPoint's 3x3 ones on bf16 Winograd F(2x2),
// core/winograd_c16.h; the event branch's on the direct kernel, see FastEventBranch::load).
// The event branch's first two backbone layers stay fp32 under bf16 (above); SuperPoint's conv1b
// has since moved to bf16 Winograd (FastSuperPoint's constructor).
Precision backbone_precision(size_t k, Precision prec) { return k < 2 ? Precision::kFp32 : prec; }
// Per channel, the mean of a 2-periodic pattern's four values (InferenceConv::pattern_response).
std::vector<float> pattern_means(const std::vector<float>& p) {
  std::vector<float> mu(p.size() / 4);
  for (size_t c = 0; c < mu.size(); ++c) mu[c] = 0.25f * ((p[4 * c] + p[4 * c + 1]) + (p[4 * c + 2] + p[4 * c + 3]));
  return mu;
}
}  // namespace

FastEventBranch::FastEventBranch(EventBranch& net, Precision prec) { load(net, prec); }

void FastEventBranch::load(EventBranch& net, Precision prec) {
  in_channels_ = net.options().in_channels;
  backbone_.clear();
  SafeTensors st;
  net.state_dict(st);
  const double eps = 1e-5;
  for (const char* l : {"l1", "l2", "l3", "l4"})
    for (int k = 0; k < 2; ++k) {
      const std::string b = std::string("backbone.") + l + "." + std::to_string(k);
      backbone_.push_back(conv_relu_bn(st, b + ".0", b + ".2", eps, backbone_precision(backbone_.size(), prec)));
    }
  // Each layer packs only its own precision's weights (the fp32 ones, Winograd's above all, took
  // 60 ms of a distillation step that reloads its EMA teacher). The detector head stays fp32 (above).
  det1_ = conv_relu_bn(st, "detector_head._detH1.0", "detector_head._detH1.2", eps, Precision::kFp32);
  det2_ = conv_bn_folded(st, "detector_head._detH2.0", "detector_head._detH2.1", eps, Precision::kFp32);
  des1_ = conv_relu_bn(st, "descriptor_head._desH1.0", "descriptor_head._desH1.2", eps, prec);
  des2_ = conv_bn_folded(st, "descriptor_head._desH2.0", "descriptor_head._desH2.1", eps, prec);
  // The bf16 layers keep the direct kernel here, not bf16 Winograd (core/winograd_c16.h) as
  // SuperPoint's do: with it the pretrained branch's keypoint agreement with fp32 fell 0.15-0.35
  // points (means over 11 edge-like densities: 264x352 99.19 -> 98.86%, 480x640 99.17 -> 98.94%,
  // 720x1280 99.20 -> 99.06%), for 8-10% less time; SuperPoint's stayed at 99.5-99.8%.
  for (InferenceConv* l : {&backbone_[2], &backbone_[3], &backbone_[4], &backbone_[5], &backbone_[6], &backbone_[7], &des1_})
    if (l->precision() == Precision::kBf16) l->set_winograd(false);
  // Under bf16 the dense kernel runs l1.0 and l1.1 (fp32, 10% and 36% of the FLOPs) on F(4x4, 3x3):
  // 1.3x and 1.26x F(2x2) at 480x640, and its rounding (about 1e-4 of the magnitudes,
  // core/winograd.h) is two orders below the bf16 layers after it. The sparse path keeps F(2x2)'s
  // 2x2 tiles (F(4x4) has no tile list), so under bf16 it equals the dense path with
  // set_dense_winograd4(false) bit for bit.
  for (auto [f4, k] : {std::pair{&l1a_f4_, 0}, {&l1b_f4_, 1}}) {
    *f4 = InferenceConv();
    if (effective_precision(prec) == Precision::kBf16 && backbone_[static_cast<size_t>(k)].uses_winograd()) {
      *f4 = backbone_[static_cast<size_t>(k)];
      f4->set_winograd4(true);
    }
  }
}

void FastEventBranch::set_centred(bool on) {
  centred_ = on;
  if (on) return;
  for (InferenceConv& l : backbone_) l.set_input_offsets(nullptr);
  des1_.set_input_offsets(nullptr);
}

const InferenceConv& FastEventBranch::dense_layer(int k) const {
  const InferenceConv& f4 = k == 0 ? l1a_f4_ : l1b_f4_;
  return dense_f4_ && f4.uses_winograd4() ? f4 : backbone_[static_cast<size_t>(k)];
}

void FastEventBranch::set_dense_winograd4(bool on) { dense_f4_ = on; }

void FastEventBranch::set_band_rows(int64_t rows, int64_t min_pixels) {
  if (rows != 0 && (rows < 4 || rows % 4)) fail("FastEventBranch", "band rows ", rows, " must be a multiple of 4 (or 0: no bands)");
  if (min_pixels < 0) fail("FastEventBranch", "band min_pixels ", min_pixels, " must be >= 0");
  band_rows_ = rows;
  band_min_pixels_ = min_pixels;
}

// Pooled l1.1 rows [y0 / 2, y1 / 2) from l1.1 rows [y0, y1), which read l1.0 rows [y0 - 1, y1 + 1).
// l1.0 runs on input rows [y0 - 4, y1 + 4), clipped at the border (where the zero padding is the
// true one): bands start on multiples of 4, so both layers' F(4x4) and F(2x2) tiles line up with
// the whole map's, and the rows l1.1 reads come from tiles whose every input row is in the band
// but the one their output rows never use (F(4x4): rows 1-3 of a tile never read its first input
// row, row 0 never its last; F(2x2) likewise). l1.0's direct pixels are GEMM columns whatever the
// map's height. So the outputs are the unbanded ones bit for bit; l1.0's rows next to a cut are
// wrong and never read.
void FastEventBranch::dense_front(const Tensor& x, float* y) {
  const int64_t C = x.dim(0), H = x.dim(1), W = x.dim(2), C1 = backbone_[0].out_channels(),
                C2 = backbone_[1].out_channels(), rows = std::min(band_rows_, H);
  const InferenceConv &l1a = dense_layer(0), &l1b = dense_layer(1);
  ensure(band_in_, static_cast<size_t>(C * (rows + 8) * W));
  ensure(band1_, static_cast<size_t>(C1 * (rows + 8) * W));
  ensure(band2_, static_cast<size_t>(C2 * (rows + 8) / 2 * W / 2));
  for (int64_t y0 = 0; y0 < H; y0 += rows) {
    const int64_t y1 = std::min(H, y0 + rows), i0 = std::max<int64_t>(0, y0 - 4), i1 = std::min(H, y1 + 4), hb = i1 - i0;
    for (int64_t c = 0; c < C; ++c)
      std::memcpy(band_in_.data() + c * hb * W, x.data() + (c * H + i0) * W, static_cast<size_t>(hb * W) * sizeof(float));
    l1a.forward(band_in_.data(), hb, W, band1_.data());
    l1b.forward_rows_pooled(band1_.data(), hb, W, y0 - i0, y1 - i0, band2_.data());  // [C2, hb / 2, W / 2]
    const int64_t n = (y1 - y0) / 2 * (W / 2);
    for (int64_t c = 0; c < C2; ++c)
      std::memcpy(y + (c * (H / 2) + y0 / 2) * (W / 2), band2_.data() + (c * (hb / 2) + (y0 - i0) / 2) * (W / 2),
                  static_cast<size_t>(n) * sizeof(float));
  }
}

const InferenceOutput& FastEventBranch::run(const Tensor& x, bool sparse, SparseStats* stats) {
  check_ndim("FastEventBranch", "input", x, 3);
  const int64_t C = x.dim(0), H = x.dim(1), W = x.dim(2);
  if (C != in_channels_ || H % 8 || W % 8)
    fail("FastEventBranch", "input ", shape_str(x.shape()), ": expected [", in_channels_, ", H, W] with H, W multiples of 8");
  // The dense path on large maps computes l1.0, l1.1 and the fused pool in bands (dense_front): no
  // full-resolution map, so the buffers are half-resolution ones (720x1280 fp32: max RSS 458 ->
  // 321 MB, 1% faster). Smaller maps stay whole: each band recomputes 4 rows of l1.0, which cost
  // 4% at 264x352. The sparse path writes full-resolution maps.
  const bool banded = !sparse && band_rows_ > 0 && backbone_[1].uses_winograd() && H * W >= band_min_pixels_;
  ensure(a_, static_cast<size_t>(64 * H * W / (banded ? 4 : 1)));
  ensure(b_, static_cast<size_t>(64 * H * W / (banded ? 4 : 1)));
  Region r;
  r.pattern.assign(static_cast<size_t>(4 * C), 0.f);
  r.dense = !sparse;
  if (sparse) {
    r.dirty.assign(static_cast<size_t>(H * W), 0);
    for (int64_t c = 0; c < C; ++c)
      for (int64_t p = 0; p < H * W; ++p) r.dirty[static_cast<size_t>(p)] |= x[c * H * W + p] != 0;
  }
  if (stats) stats->computed_fraction.assign(8, 1.0);
  int64_t h = H, w = W;
  const float* in = x.data();
  bool pooled = false;  // the previous layer fused the max-pool that follows it
  int swaps = 0;        // parity: each run starts with the same buffer as a_ (below)
  int k0 = 0;
  if (banded) {  // b_ holds l1.1's pooled output, as after the loop's first two layers
    dense_front(x, b_.data());
    in = b_.data();
    pooled = true;
    k0 = 2;
  }
  for (int k = k0; k < 8; ++k) {
    if ((k == 2 || k == 4 || k == 6) && !pooled) {  // max-pool after each pair
      const int64_t Cin = backbone_[static_cast<size_t>(k - 1)].out_channels();
      pool(a_.data(), Cin, h, w, b_.data(), r);
      in = b_.data();
    }
    if (k == 2 || k == 4 || k == 6) h /= 2, w /= 2;
    // The pair's second conv fuses the max-pool after it where it can (Winograd: l1.1 in both
    // precisions, l2.1 and l3.1 in fp32): its full-resolution output is never written.
    const InferenceConv* dense_cv = k < 2 ? &dense_layer(k) : nullptr;
    pooled = run_conv(backbone_[static_cast<size_t>(k)], in, k == 0 ? nullptr : b_.data(), h, w, a_.data(), r,
                      stats ? &stats->computed_fraction[static_cast<size_t>(k)] : nullptr, k == 1 || k == 3 || k == 5, dense_cv,
                      centred_);
    if (k % 2 == 0 || pooled) {  // the next conv reads b_ (the second conv of a pair writes a_)
      std::swap(a_, b_);
      swaps ^= 1;
      in = b_.data();
    }
  }
  // a_ now holds l4.1's output [128, h, w]: complete for the heads.
  fill_clean(r, nullptr, h, w, a_.data());
  copy_out(out_.features, a_.data(), 128, h, w);
  ensure(head_, static_cast<size_t>(256 * h * w));
  det1_.forward(a_.data(), h, w, head_.data());
  ensure(b_, static_cast<size_t>(256 * h * w));
  det2_.forward(head_.data(), h, w, b_.data());
  copy_out(out_.logits, b_.data(), 65, h, w);
  if (centred_ && des1_.takes_input_offsets()) des1_.set_input_offsets(channel_offsets(a_.data(), 128, h, w).data());
  des1_.forward(a_.data(), h, w, head_.data());
  des2_.forward(head_.data(), h, w, b_.data());
  copy_out(out_.descriptors, b_.data(), des2_.out_channels(), h, w);
  // With fused pools the buffer b_ starts as only ever holds quarter-resolution maps: keeping the
  // roles fixed from run to run leaves its other pages untouched (a second run that swapped them
  // faulted in 180 MB at 720x1280).
  if (swaps) std::swap(a_, b_);
  return out_;
}

void FastSuperPoint::set_band_rows(int64_t rows) {
  if (rows != 0 && (rows < 4 || rows % 4)) fail("FastSuperPoint", "band rows ", rows, " must be a multiple of 4 (or 0: no bands)");
  band_rows_ = rows;
}

FastSuperPoint::FastSuperPoint(SuperPoint& net, Precision prec, int64_t height, int64_t width) {
  std::thread warm;
  if (height > 0 && width > 0)
    warm = std::thread([this, height, width] {
      allocate(height, width);
      for (Tensor* t : {&a_, &b_, &head_, &band1_, &band2_, &win_p_, &win_a_, &win_b_, &out_.features, &out_.logits, &out_.descriptors})
        for (int64_t i = 0; i < t->numel(); i += 1024) (*t)[i] = 0;  // one write per 4 KiB page
    });
  SafeTensors st;
  net.state_dict(st);
  ConvEpilogue relu;
  relu.relu = true;
  // Under bf16 only conv1a (one input channel: the photograph itself) stays fp32 here. conv1b runs
  // bf16 Winograd F(2x2) on the c16 layout (core/winograd_c16.h) like the deeper layers: 1.06-1.12x
  // the fp32 F(4x4, 3x3) it had (graf3, 1024x1024 and 480x640, three alternating pairs), and the
  // top-1024 keypoints of graf1 / graf3 / building / leuvenA / home still agree with fp32's at
  // 99.5 / 99.1 / 99.1 / 99.9 / 99.3 % (480x640) and 99.8 / 99.6 / 99.0 / 99.5 / 99.5 % (1024x1024).
  for (const char* n : {"conv1a", "conv1b", "conv2a", "conv2b", "conv3a", "conv3b", "conv4a", "conv4b"})
    backbone_.emplace_back(st.get(std::string(n) + ".weight"), st.get(std::string(n) + ".bias"), relu,
                           backbone_.empty() ? Precision::kFp32 : prec);
  pa_ = InferenceConv(st.get("convPa.weight"), st.get("convPa.bias"), relu);  // the detector head stays fp32 (above)
  pb_ = InferenceConv(st.get("convPb.weight"), st.get("convPb.bias"), {});
  da_ = InferenceConv(st.get("convDa.weight"), st.get("convDa.bias"), relu, prec);
  db_ = InferenceConv(st.get("convDb.weight"), st.get("convDb.bias"), {}, prec);
  if (warm.joinable()) warm.join();
}

void FastSuperPoint::set_centred(bool on) {
  centred_ = on;
  if (on) return;
  for (InferenceConv& l : backbone_) l.set_input_offsets(nullptr);
  da_.set_input_offsets(nullptr);
}

void FastSuperPoint::centre_banded(const Tensor& x) {
  // The banded layers' offsets: the network's response to a flat image of x's mean grey, the
  // commonest content of a photograph, layer by layer (the pool of a 2-periodic pattern is the
  // max of its four values). A function of x's mean alone, so every banding gets the same bits.
  const int64_t n = x.numel();
  double g = 0;
  for (int64_t r = 0; r < x.dim(1); ++r) {
    float acc = 0;
    for (int64_t j = 0; j < x.dim(2); ++j) acc += x[r * x.dim(2) + j];
    g += acc;
  }
  std::vector<float> p = backbone_[0].pattern_response(std::vector<float>(4, static_cast<float>(g / static_cast<double>(n))));
  for (size_t k = 1; k < 4; ++k) {
    backbone_[k].set_input_offsets(pattern_means(p).data());
    p = backbone_[k].pattern_response(p);
    if (k == 1) fold_pattern(p);  // the max-pool after conv1b
  }
}

void FastSuperPoint::allocate(int64_t H, int64_t W) {
  // SuperPoint's widths (fixed by the architecture; the warm-up thread runs before backbone_ exists).
  const int64_t hb = std::min(H, band(H) + 4), cap = window_rows(band(H));
  const int64_t h = H / 8, w = W / 8, quarter = (H / 4) * (W / 4);
  ensure(band1_, static_cast<size_t>(64 * hb * W));
  ensure(band2_, static_cast<size_t>(64 * (hb / 2) * (W / 2)));  // conv1b pooled in its output stage
  for (Tensor* t : {&win_p_, &win_a_, &win_b_}) ensure(*t, static_cast<size_t>(64 * cap * (W / 2)));
  // conv3a .. conv4b ping-pong at quarter resolution (128 channels at most); b_ holds the heads' outputs too.
  ensure(a_, static_cast<size_t>(128 * quarter));
  ensure(b_, static_cast<size_t>(std::max(128 * quarter, 256 * h * w)));
  ensure(head_, static_cast<size_t>(256 * h * w));
  for (auto [t, c] : {std::pair{&out_.features, int64_t{128}}, {&out_.logits, int64_t{65}}, {&out_.descriptors, int64_t{256}}})
    if (t->shape() != Shape{c, h, w}) *t = Tensor::empty({c, h, w});
}

namespace {
// 2x2 max-pool of rows [r0, r1) (even) of a [C, rows, W] buffer into rows [r0 / 2, ...) + `to` of
// a [C, out_rows, W / 2] one (row indices relative to each buffer).
void pool_rows(const float* x, int64_t C, int64_t rows, int64_t W, int64_t r0, int64_t r1, float* y, int64_t out_rows, int64_t to) {
  const int64_t w2 = W / 2;
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c)
      for (int64_t r = r0; r < r1; r += 2) {
        const float* a = x + (c * rows + r) * W;
        const float* b = a + W;
        float* o = y + (c * out_rows + to + (r - r0) / 2) * w2;
        for (int64_t j = 0; j < w2; ++j) o[j] = std::max(std::max(a[2 * j], a[2 * j + 1]), std::max(b[2 * j], b[2 * j + 1]));
      }
  });
}
}  // namespace

const InferenceOutput& FastSuperPoint::run(const Tensor& x) {
  check_ndim("FastSuperPoint", "input", x, 3);
  const int64_t H = x.dim(1), W = x.dim(2);
  if (x.dim(0) != 1 || H % 8 || W % 8) fail("FastSuperPoint", "input ", shape_str(x.shape()), ": expected [1, H, W], multiples of 8");
  // Full resolution, banded: pooled rows [y0 / 2, y1 / 2) from conv1b rows [y0, y1), which need
  // conv1a rows [y0 - 1, y1 + 1) and so input rows [y0 - 2, y1 + 2) (clipped at the image border,
  // where the zero padding is the true one). conv1a's rows next to a band cut are discarded;
  // conv1b computes only rows [y0, y1).
  // Half resolution, a sliding window: pool1, conv2a and conv2b outputs share one window of the
  // last `cap` half-resolution rows [q1 - cap, q1), moved down by each band's rows. conv2a computes
  // rows up to q1 - 2 (its next row needs pool1 rows not yet there), conv2b up to two rows behind
  // conv2a, pool2 writes their quarter-resolution rows: nothing is computed twice. Rows above the
  // image start out zero, the padding itself. Band and window offsets stay even, so Winograd
  // tiles line up with the whole image's: the outputs are the unbanded network's bit for bit.
  const int64_t C2 = backbone_[1].out_channels(), C3 = backbone_[2].out_channels(), C4 = backbone_[3].out_channels();
  const int64_t rows = band(H), cap = window_rows(rows), H2 = H / 2, W2 = W / 2, H4 = H / 4, W4 = W / 4;
  allocate(H, W);
  if (centred_) centre_banded(x);
  int64_t a0 = 0, b0 = 0;  // the next conv2a and conv2b rows (half resolution)
  for (int64_t y0 = 0; y0 < H; y0 += rows) {
    const int64_t y1 = std::min(H, y0 + rows), i0 = std::max<int64_t>(0, y0 - 2), i1 = std::min(H, y1 + 2), hb = i1 - i0;
    backbone_[0].forward(x.data() + i0 * W, hb, W, band1_.data());
    backbone_[1].forward_rows_pooled(band1_.data(), hb, W, y0 - i0, y1 - i0, band2_.data());  // [C2, hb / 2, W / 2]
    const int64_t q0 = y0 / 2, q1 = y1 / 2, sh = q1 - q0, base = q1 - cap;  // base: the window's first row
    const bool last = y1 == H;
    // Slide the windows down by this band's rows (the first band: the rows above the image are
    // zero, conv2a's and conv2b's padding), then pool the band into the window's end.
    for (auto [t, c] : {std::pair{&win_p_, C2}, {&win_a_, C3}, {&win_b_, C4}})
      for (int64_t ch = 0; ch < c; ++ch) {
        float* w0 = t->data() + ch * cap * W2;
        if (y0 == 0) std::fill_n(w0, (cap - sh) * W2, 0.f);
        else std::memmove(w0, w0 + sh * W2, static_cast<size_t>((cap - sh) * W2) * sizeof(float));
      }
    for (int64_t ch = 0; ch < C2; ++ch)  // the band's pooled rows into the window's end
      std::memcpy(win_p_.data() + (ch * cap + cap - sh) * W2, band2_.data() + (ch * (hb / 2) + (y0 - i0) / 2) * W2,
                  static_cast<size_t>(sh * W2) * sizeof(float));
    const int64_t a1 = last ? H2 : std::max(a0, q1 - 2), b1 = last ? H2 : std::max(b0, a1 - 2);
    if (a1 > a0) backbone_[2].forward_rows(win_p_.data(), cap, W2, a0 - base, a1 - base, win_a_.data());
    if (b1 > b0) {
      backbone_[3].forward_rows(win_a_.data(), cap, W2, b0 - base, b1 - base, win_b_.data());
      pool_rows(win_b_.data(), C4, cap, W2, b0 - base, b1 - base, b_.data(), H4, b0 / 2);
    }
    a0 = a1;
    b0 = b1;
  }
  int64_t h = H4, w = W4;
  const float* in = b_.data();
  for (int k = 4; k < 8; ++k) {
    if (k == 6) {
      maxpool(a_.data(), backbone_[5].out_channels(), h, w, b_.data());
      h /= 2, w /= 2;
      in = b_.data();
    }
    InferenceConv& l = backbone_[static_cast<size_t>(k)];
    if (centred_ && l.takes_input_offsets()) l.set_input_offsets(channel_offsets(in, l.in_channels(), h, w).data());
    l.forward(in, h, w, a_.data());
    if (k % 2 == 0) {
      std::swap(a_, b_);
      in = b_.data();
    }
  }
  copy_out(out_.features, a_.data(), 128, h, w);
  pa_.forward(a_.data(), h, w, head_.data());
  pb_.forward(head_.data(), h, w, b_.data());
  copy_out(out_.logits, b_.data(), 65, h, w);
  if (centred_ && da_.takes_input_offsets()) da_.set_input_offsets(channel_offsets(a_.data(), 128, h, w).data());
  da_.forward(a_.data(), h, w, head_.data());
  db_.forward(head_.data(), h, w, b_.data());
  copy_out(out_.descriptors, b_.data(), 256, h, w);
  if (one_shot_)
    for (Tensor* t : {&a_, &b_, &head_, &band1_, &band2_, &win_p_, &win_a_, &win_b_}) *t = Tensor();
  return out_;
}

Features extract_superpoint(FastSuperPoint& net, const Tensor& gray, const KeypointOptions& o, const PhaseMark& mark) {
  check_ndim("extract_superpoint", "image", gray, 2);
  Padding p;
  const Tensor x = pad_gray(gray, &p);
  const InferenceOutput& out = net.run(x.reshape({1, x.dim(2), x.dim(3)}));
  if (mark) mark("network");
  Features f = finish_features(out.logits, out.descriptors, p, gray.dim(0), gray.dim(1), nullptr, o);
  if (mark) mark("keypoints, descriptors");
  return f;
}

Features extract_events(FastEventBranch& net, const Tensor& in, const KeypointOptions& o, bool sparse, const PhaseMark& mark) {
  check_ndim("extract_events", "input", in, 3);
  const int64_t C = in.dim(0), H = in.dim(1), W = in.dim(2);
  if (C != net.in_channels()) fail("extract_events", "input has ", C, " channels, the event branch expects ", net.in_channels());
  Padding p;
  const Tensor x = pad_event_input(in, &p);
  const InferenceOutput& out = net.run(x.reshape({C, x.dim(2), x.dim(3)}), sparse);
  if (mark) mark("network");
  const Tensor mask = dilate3x3(in.slice_batch(C - 1, C).reshape({H, W}));
  Features f = finish_features(out.logits, out.descriptors, p, H, W, &mask, o);
  if (mark) mark("keypoints, descriptors");
  return f;
}

}  // namespace evn::nn
