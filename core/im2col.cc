#include "core/im2col.h"

#include <algorithm>
#include <cstring>

#include "core/error.h"
#include "core/parallel.h"

namespace evn {

void ConvShape::check(const char* op) const {
  if (C <= 0 || H <= 0 || W <= 0 || KH <= 0 || KW <= 0 || SH <= 0 || SW <= 0 || PH < 0 || PW < 0)
    fail(op, "invalid geometry C=", C, " H=", H, " W=", W, " kernel=", KH, "x", KW, " stride=", SH,
         "x", SW, " pad=", PH, "x", PW);
  if (H + 2 * PH < KH || W + 2 * PW < KW)
    fail(op, "kernel ", KH, "x", KW, " larger than padded input ", H + 2 * PH, "x", W + 2 * PW);
}

namespace {
// Output columns ow in [lo, hi) read inside the input row: 0 <= ow*SW - PW + kw < W.
std::pair<int64_t, int64_t> valid_columns(const ConvShape& s, int64_t kw) {
  const int64_t lo = s.PW - kw > 0 ? (s.PW - kw + s.SW - 1) / s.SW : 0;
  const int64_t hi = (s.W - 1 + s.PW - kw) >= 0 ? (s.W - 1 + s.PW - kw) / s.SW + 1 : 0;
  return {lo, hi};
}
}  // namespace

template <class T>
void im2col(const T* x, const ConvShape& s, int64_t p0, int64_t p1, T* col, int64_t ldcol) {
  const int64_t OW = s.OW();
  for (int64_t c = 0; c < s.C; ++c) {
    const T* xc = x + c * s.H * s.W;
    for (int64_t kh = 0; kh < s.KH; ++kh) {
      for (int64_t kw = 0; kw < s.KW; ++kw) {
        T* dst = col + ((c * s.KH + kh) * s.KW + kw) * ldcol;
        int64_t p = p0;
        while (p < p1) {
          const int64_t oh = p / OW, ow0 = p % OW;
          const int64_t ow1 = std::min(OW, ow0 + (p1 - p));
          const int64_t ih = oh * s.SH - s.PH + kh;
          T* d = dst + (p - p0);
          const int64_t n = ow1 - ow0;
          if (ih < 0 || ih >= s.H) {
            std::fill(d, d + n, T(0));
          } else {
            const T* xr = xc + ih * s.W;
            auto [lo, hi] = valid_columns(s, kw);
            lo = std::clamp(lo, ow0, ow1);
            hi = std::clamp(hi, lo, ow1);
            std::fill(d, d + (lo - ow0), T(0));
            if (s.SW == 1) {
              if (hi > lo) std::memcpy(d + (lo - ow0), xr + lo - s.PW + kw, (hi - lo) * sizeof(T));
            } else {
              for (int64_t ow = lo; ow < hi; ++ow) d[ow - ow0] = xr[ow * s.SW - s.PW + kw];
            }
            std::fill(d + (hi - ow0), d + n, T(0));
          }
          p += n;
        }
      }
    }
  }
}

template <class T>
void col2im(const T* col, const ConvShape& s, int64_t ldcol, T* x) {
  const int64_t OH = s.OH(), OW = s.OW();
  parallel_for(0, s.C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) {
      T* xc = x + c * s.H * s.W;
      for (int64_t kh = 0; kh < s.KH; ++kh) {
        for (int64_t kw = 0; kw < s.KW; ++kw) {
          const T* src = col + ((c * s.KH + kh) * s.KW + kw) * ldcol;
          auto [lo, hi] = valid_columns(s, kw);
          lo = std::min(lo, OW);
          hi = std::clamp(hi, lo, OW);
          for (int64_t oh = 0; oh < OH; ++oh) {
            const int64_t ih = oh * s.SH - s.PH + kh;
            if (ih < 0 || ih >= s.H) continue;
            T* xr = xc + ih * s.W - s.PW + kw;
            const T* sr = src + oh * OW;
            if (s.SW == 1) {
              for (int64_t ow = lo; ow < hi; ++ow) xr[ow] += sr[ow];
            } else {
              for (int64_t ow = lo; ow < hi; ++ow) xr[ow * s.SW] += sr[ow];
            }
          }
        }
      }
    }
  });
}

template void im2col<float>(const float*, const ConvShape&, int64_t, int64_t, float*, int64_t);
template void im2col<double>(const double*, const ConvShape&, int64_t, int64_t, double*, int64_t);
template void col2im<float>(const float*, const ConvShape&, int64_t, float*);
template void col2im<double>(const double*, const ConvShape&, int64_t, double*);

}  // namespace evn
