#include "nn/module.h"

#include <set>

#include "core/sha1.h"

namespace evn::nn {

void Module::train(bool on) {
  training_ = on;
  for (auto& [n, c] : children_) c->train(on);
}

void Module::set_precision(Precision p) {
  precision_ = p;
  for (auto& [n, c] : children_) c->set_precision(p);
}

Var& Module::register_parameter(const std::string& name, Tensor init, bool trainable) {
  params_.emplace_back(name, Parameter{Var(std::move(init), trainable), trainable});
  return params_.back().second.var;
}

Tensor& Module::register_buffer(const std::string& name, Tensor init) {
  buffers_.emplace_back(name, std::move(init));
  return buffers_.back().second;
}

TensorT<int64_t>& Module::register_int_buffer(const std::string& name, TensorT<int64_t> init) {
  int_buffers_.emplace_back(name, std::move(init));
  return int_buffers_.back().second;
}

std::vector<std::pair<std::string, Parameter*>> Module::named_parameters(const std::string& prefix) {
  std::vector<std::pair<std::string, Parameter*>> r;
  for (auto& [n, p] : params_) r.emplace_back(prefix + n, &p);
  for (auto& [n, c] : children_) {
    auto sub = c->named_parameters(prefix + n + ".");
    r.insert(r.end(), sub.begin(), sub.end());
  }
  return r;
}

std::vector<std::pair<std::string, Tensor*>> Module::named_buffers(const std::string& prefix) {
  std::vector<std::pair<std::string, Tensor*>> r;
  for (auto& [n, b] : buffers_) r.emplace_back(prefix + n, &b);
  for (auto& [n, c] : children_) {
    auto sub = c->named_buffers(prefix + n + ".");
    r.insert(r.end(), sub.begin(), sub.end());
  }
  return r;
}

std::vector<std::pair<std::string, TensorT<int64_t>*>> Module::named_int_buffers(const std::string& prefix) {
  std::vector<std::pair<std::string, TensorT<int64_t>*>> r;
  for (auto& [n, b] : int_buffers_) r.emplace_back(prefix + n, &b);
  for (auto& [n, c] : children_) {
    auto sub = c->named_int_buffers(prefix + n + ".");
    r.insert(r.end(), sub.begin(), sub.end());
  }
  return r;
}

std::vector<Var> Module::trainable_parameters() {
  std::vector<Var> r;
  for (auto& [n, p] : named_parameters())
    if (p->trainable) r.push_back(p->var);
  return r;
}

int64_t Module::parameter_count(bool trainable_only) {
  int64_t c = 0;
  for (auto& [n, p] : named_parameters())
    if (p->trainable || !trainable_only) c += p->var.value().numel();
  return c;
}

void Module::zero_grad() {
  for (auto& [n, p] : named_parameters()) p->var.zero_grad();
}

void Module::state_dict(SafeTensors& st, const std::string& prefix) {
  for (auto& [n, p] : named_parameters(prefix)) st.put(n, p->var.value());
  for (auto& [n, b] : named_buffers(prefix)) st.put(n, *b);
  for (auto& [n, b] : named_int_buffers(prefix)) st.put_i64(n, *b);
}

void Module::load_state_dict(const SafeTensors& st, const std::string& prefix) {
  auto check = [](const std::string& n, const Shape& want, const Shape& got) {
    if (want != got)
      fail("load_state_dict", "'", n, "' has shape ", shape_str(got), ", the module expects ", shape_str(want));
  };
  for (auto& [n, p] : named_parameters(prefix)) {
    if (!st.has(n)) fail("load_state_dict", "missing parameter '", n, "'");
    Tensor t = st.get(n);
    check(n, p->var.value().shape(), t.shape());
    p->var.value().copy_from(t);
  }
  for (auto& [n, b] : named_buffers(prefix)) {
    if (!st.has(n)) fail("load_state_dict", "missing buffer '", n, "'");
    Tensor t = st.get(n);
    check(n, b->shape(), t.shape());
    b->copy_from(t);
  }
  for (auto& [n, b] : named_int_buffers(prefix)) {
    if (!st.has(n)) fail("load_state_dict", "missing buffer '", n, "'");
    TensorT<int64_t> t = st.get_i64(n);
    check(n, b->shape(), t.shape());
    b->copy_from(t);
  }
}

void Module::load_pth(const PthFile& f, const std::string& prefix, bool strict) {
  std::set<std::string> used;
  auto get = [&](const std::string& n, const Shape& want) -> const PthTensor& {
    const PthTensor* t = f.find(n);
    if (!t) fail("load_pth", f.path, ": missing '", n, "'");
    if (Shape(t->shape.begin(), t->shape.end()) != want)
      fail("load_pth", f.path, ": '", n, "' has shape ", shape_str(Shape(t->shape.begin(), t->shape.end())),
           ", the module expects ", shape_str(want));
    used.insert(n);
    return *t;
  };
  auto copy_float = [&](const std::string& n, Tensor& dst) {
    const PthTensor& t = get(n, dst.shape());
    if (t.values.empty() && t.numel() > 0) fail("load_pth", f.path, ": '", n, "' is ", t.dtype, ", a float tensor is expected");
    std::copy(t.values.begin(), t.values.end(), dst.data());
  };
  for (auto& [n, p] : named_parameters(prefix)) copy_float(n, p->var.value());
  for (auto& [n, b] : named_buffers(prefix)) copy_float(n, *b);
  for (auto& [n, b] : named_int_buffers(prefix)) {
    const PthTensor& t = get(n, b->shape());
    if (t.ints.empty() && t.numel() > 0) fail("load_pth", f.path, ": '", n, "' is ", t.dtype, ", an integer tensor is expected");
    std::copy(t.ints.begin(), t.ints.end(), b->data());
  }
  if (strict)
    for (const PthTensor& t : f.tensors)
      if (!used.count(t.name) && t.name.rfind(prefix, 0) == 0)
        fail("load_pth", f.path, ": unexpected key '", t.name, "' (not in this module)");
}

std::map<std::string, std::string> weights_metadata(const std::string& architecture, const nlohmann::json& recipe,
                                                    const std::string& format) {
  const std::string r = recipe.dump();  // nlohmann's objects keep keys sorted: canonical
  return {{"format", format}, {"architecture", architecture}, {"evnexus_version", evnexus_version()},
          {"recipe", r}, {"recipe_sha1", sha1_hex(r)}};
}

void Module::save(const std::string& path, const std::map<std::string, std::string>& metadata) {
  SafeTensors st;
  state_dict(st);
  st.metadata() = metadata;
  st.save(path);
}

void Module::load(const std::string& path) {
  try {
    load_state_dict(SafeTensors::load(path));
  } catch (const Error& e) {
    throw Error(std::string(e.what()) + " (file " + path + ")");
  }
}

void Module::copy_from(Module& other) {
  auto a = named_parameters(), b = other.named_parameters();
  auto ab = named_buffers(), bb = other.named_buffers();
  auto ai = named_int_buffers(), bi = other.named_int_buffers();
  if (a.size() != b.size() || ab.size() != bb.size() || ai.size() != bi.size())
    fail("copy_from", "modules differ in structure");
  for (size_t i = 0; i < a.size(); ++i) a[i].second->var.value().copy_from(b[i].second->var.value());
  for (size_t i = 0; i < ab.size(); ++i) ab[i].second->copy_from(*bb[i].second);
  for (size_t i = 0; i < ai.size(); ++i) ai[i].second->copy_from(*bi[i].second);
}

}  // namespace evn::nn
