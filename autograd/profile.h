#pragma once
// Per-op wall times of training steps (`evnexus bench step --profile`). Ops run one after another on
// the calling thread, so an op's forward time is the time since the previous op was recorded (or
// since op_profile_mark()); its backward time is its closure's. Rows are op instances, keyed by
// their order within a step (the k-th op recorded after a mark), summed over the steps profiled.
// Off by default: one atomic load per op.
#include <cstdint>
#include <string>
#include <vector>

#include "core/tensor.h"

namespace evn::ag {

struct OpProfileRow {
  std::string op;
  Shape shape;  // the op's output
  double forward_s = 0, backward_s = 0;
  int64_t calls = 0;
};

void set_op_profiling(bool on);
bool op_profiling();
void op_profile_mark();  // a step starts: forward timing from here, op order from 0
void reset_op_profile();
std::vector<OpProfileRow> op_profile();

namespace detail {
int32_t profile_forward(const char* op, const Shape& shape);  // the row, or -1 when off
void profile_backward(int32_t row, double seconds);
void profile_set_shape(int32_t row, const Shape& shape);  // for an op whose value is computed lazily
double profile_now();
}  // namespace detail

}  // namespace evn::ag
