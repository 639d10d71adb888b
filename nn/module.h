#pragma once
// Module tree with PyTorch state_dict names ("backbone.l1.0.0.weight"): parameters (trainable or
// frozen), float buffers (BN running stats) and int64 buffers (num_batches_tracked).
#include <deque>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "autograd/var.h"
#include "core/precision.h"
#include "core/pth.h"
#include "core/safetensors.h"

namespace evn::nn {

using ag::Var;

// Metadata every EvNexus weights file carries: "format", "architecture" ("event" / "superpoint"),
// "evnexus_version", "recipe" (how the weights were made, canonical JSON: sorted keys, no spaces)
// and "recipe_sha1" (its SHA-1), so a result can name exactly which weights produced it.
std::map<std::string, std::string> weights_metadata(const std::string& architecture, const nlohmann::json& recipe,
                                                    const std::string& format = "evnexus-weights");

struct Parameter {
  Var var;               // value + grad; requires_grad follows `trainable`
  bool trainable = true;
};

class Module {
 public:
  virtual ~Module() = default;
  virtual Var forward(const Var& x) = 0;

  virtual void train(bool on = true);
  // The GEMM precision of every convolution in this module and below (core/precision.h); the
  // parameters, their gradients and all other arithmetic stay fp32.
  void set_precision(Precision p);
  Precision precision() const { return precision_; }
  void eval() { train(false); }
  bool training() const { return training_; }

  std::vector<std::pair<std::string, Parameter*>> named_parameters(const std::string& prefix = "");
  std::vector<std::pair<std::string, Tensor*>> named_buffers(const std::string& prefix = "");
  std::vector<std::pair<std::string, TensorT<int64_t>*>> named_int_buffers(const std::string& prefix = "");
  std::vector<Var> trainable_parameters();
  int64_t parameter_count(bool trainable_only = true);
  void zero_grad();

  // state_dict as safetensors: parameters and buffers under their names (plus `prefix`).
  void state_dict(SafeTensors& st, const std::string& prefix = "");
  // Loads every entry this module has; missing or mis-shaped entries throw naming the key.
  void load_state_dict(const SafeTensors& st, const std::string& prefix = "");
  // A PyTorch state_dict read by core/pth.h: every parameter and buffer must be there with its
  // shape (errors name the key); with strict, keys the module lacks are an error too.
  void load_pth(const PthFile& f, const std::string& prefix = "", bool strict = true);
  void save(const std::string& path, const std::map<std::string, std::string>& metadata = {});
  void load(const std::string& path);
  // Copies all values (parameters and buffers) from a module of the same structure.
  void copy_from(Module& other);

 protected:
  Var& register_parameter(const std::string& name, Tensor init, bool trainable = true);
  Tensor& register_buffer(const std::string& name, Tensor init);
  TensorT<int64_t>& register_int_buffer(const std::string& name, TensorT<int64_t> init);
  template <class M>
  std::shared_ptr<M> register_module(const std::string& name, std::shared_ptr<M> m) {
    children_.emplace_back(name, m);
    return m;
  }

 private:
  bool training_ = true;
  Precision precision_ = Precision::kFp32;
  // deques: registered members are referenced by pointer, so growth must not move them.
  std::deque<std::pair<std::string, Parameter>> params_;
  std::deque<std::pair<std::string, Tensor>> buffers_;
  std::deque<std::pair<std::string, TensorT<int64_t>>> int_buffers_;
  std::vector<std::pair<std::string, std::shared_ptr<Module>>> children_;
};

}  // namespace evn::nn
