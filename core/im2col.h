#pragma once
// im2col: x[C,H,W] -> col[C*KH*KW, OH*OW], row r = (c*KH + kh)*KW + kw, column p = oh*OW + ow,
// col[r,p] = x[c, oh*SH - PH + kh, ow*SW - PW + kw] (0 outside). col2im is its exact adjoint.
#include <cstdint>

namespace evn {

struct ConvShape {
  int64_t C, H, W;      // input channels and size
  int64_t KH, KW;       // kernel
  int64_t SH, SW;       // stride
  int64_t PH, PW;       // zero padding
  int64_t OH() const { return (H + 2 * PH - KH) / SH + 1; }
  int64_t OW() const { return (W + 2 * PW - KW) / SW + 1; }
  int64_t K() const { return C * KH * KW; }
  int64_t P() const { return OH() * OW(); }
  void check(const char* op) const;  // positive sizes, output at least 1x1
};

// Writes columns [p0, p1) of col (row stride ldcol; column p0 lands at col[r*ldcol + 0]).
template <class T>
void im2col(const T* x, const ConvShape& s, int64_t p0, int64_t p1, T* col, int64_t ldcol);

// x += col2im(col) for all P columns (row stride ldcol). Parallel over channels: deterministic.
template <class T>
void col2im(const T* col, const ConvShape& s, int64_t ldcol, T* x);

}  // namespace evn
