#include "train/ema.h"

#include <string>

namespace evn::train {

void EmaOptions::check() const {
  if (!(momentum >= 0 && momentum <= 1) || start_step < 0)
    fail("Ema", "invalid momentum=", momentum, " start_step=", start_step);
}

Ema::Ema(nn::Module& teacher, nn::Module& student, EmaOptions o) : teacher_(teacher), student_(student), o_(o) {
  o.check();
  if (teacher.named_parameters().size() != student.named_parameters().size())
    fail("Ema", "teacher and student differ in structure");
}

namespace {

// t = m * t + (1 - m) * s; `what` names the tensor in the error ("parameter 'x'").
void average_into(Tensor& t, const Tensor& s, float m, const std::string& what) {
  if (t.shape() != s.shape()) fail("Ema", what, " shapes differ");
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = m * t[i] + (1.f - m) * s[i];
}

}  // namespace

bool Ema::update(long step) {
  if (step < o_.start_step) return false;
  const float m = static_cast<float>(o_.momentum);
  auto tp = teacher_.named_parameters(), sp = student_.named_parameters();
  for (size_t k = 0; k < tp.size(); ++k)
    average_into(tp[k].second->var.value(), sp[k].second->var.value(), m, "parameter '" + tp[k].first + "'");
  auto tb = teacher_.named_buffers(), sb = student_.named_buffers();
  if (tb.size() != sb.size()) fail("Ema", "teacher and student differ in buffers");
  for (size_t k = 0; k < tb.size(); ++k) average_into(*tb[k].second, *sb[k].second, m, "buffer '" + tb[k].first + "'");
  auto ti = teacher_.named_int_buffers(), si = student_.named_int_buffers();
  for (size_t k = 0; k < ti.size(); ++k) ti[k].second->copy_from(*si[k].second);
  return true;
}

}  // namespace evn::train
