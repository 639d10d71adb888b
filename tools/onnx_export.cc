#include "tools/onnx_export.h"

#include <onnx/onnx_pb.h>

#include "core/error.h"
#include "core/file_io.h"
#include "core/safetensors.h"

namespace evn::tools {

namespace {

class GraphBuilder {
 public:
  explicit GraphBuilder(const std::string& name, SafeTensors st) : st_(std::move(st)) {
    model_.set_ir_version(8);
    model_.set_producer_name("EvNexus");
    model_.set_producer_version("1");
    auto* op = model_.add_opset_import();
    op->set_domain("");
    op->set_version(13);
    g_ = model_.mutable_graph();
    g_->set_name(name);
  }
  // Float tensors [1, C, H, W]: the input with symbolic H, W; outputs at 1/8 of them.
  void input(const std::string& name, int64_t channels) { value_info(g_->add_input(), name, channels, "H", "W"); }
  void output(const std::string& name, int64_t channels) { value_info(g_->add_output(), name, channels, "H/8", "W/8"); }
  // The state_dict tensor as an initializer named after its key.
  std::string weight(const std::string& key) {
    if (!st_.has(key)) fail("export", "missing weight ", key);
    const Tensor t = st_.get(key);
    auto* init = g_->add_initializer();
    init->set_name(key);
    init->set_data_type(onnx::TensorProto::FLOAT);
    for (int64_t d : t.shape()) init->add_dims(d);
    init->set_raw_data(std::string(reinterpret_cast<const char*>(t.data()), static_cast<size_t>(t.numel()) * 4));
    return key;
  }
  std::string node(const std::string& op, const std::vector<std::string>& in, const std::string& out,
                   const std::vector<std::pair<std::string, std::vector<int64_t>>>& ints = {},
                   const std::vector<std::pair<std::string, float>>& floats = {}) {
    auto* n = g_->add_node();
    n->set_op_type(op);
    n->set_name(out);
    for (const auto& i : in) n->add_input(i);
    n->add_output(out);
    for (const auto& [k, v] : ints) {
      auto* a = n->add_attribute();
      a->set_name(k);
      a->set_type(onnx::AttributeProto::INTS);
      for (int64_t x : v) a->add_ints(x);
    }
    for (const auto& [k, v] : floats) {
      auto* a = n->add_attribute();
      a->set_name(k);
      a->set_type(onnx::AttributeProto::FLOAT);
      a->set_f(v);
    }
    return out;
  }
  std::string conv(const std::string& x, const std::string& prefix, int64_t k, const std::string& out) {
    const int64_t p = k / 2;
    return node("Conv", {x, weight(prefix + ".weight"), weight(prefix + ".bias")}, out,
                {{"kernel_shape", {k, k}}, {"pads", {p, p, p, p}}, {"strides", {1, 1}}});
  }
  std::string relu(const std::string& x) { return node("Relu", {x}, x + "_relu"); }
  std::string bn(const std::string& x, const std::string& prefix, const std::string& out) {
    return node("BatchNormalization",
                {x, weight(prefix + ".weight"), weight(prefix + ".bias"), weight(prefix + ".running_mean"),
                 weight(prefix + ".running_var")},
                out, {}, {{"epsilon", 1e-5f}, {"momentum", 0.9f}});
  }
  std::string pool(const std::string& x) {
    return node("MaxPool", {x}, x + "_pool", {{"kernel_shape", {2, 2}}, {"strides", {2, 2}}});
  }
  void save(const std::string& path) {
    std::string bytes;
    if (!model_.SerializeToString(&bytes)) fail("export", path, ": ONNX serialisation failed");
    write_file_atomic(path, bytes.data(), bytes.size());
  }

 private:
  static void value_info(onnx::ValueInfoProto* v, const std::string& name, int64_t channels, const char* h,
                         const char* w) {
    v->set_name(name);
    auto* t = v->mutable_type()->mutable_tensor_type();
    t->set_elem_type(onnx::TensorProto::FLOAT);
    auto* s = t->mutable_shape();
    s->add_dim()->set_dim_value(1);
    s->add_dim()->set_dim_value(channels);
    s->add_dim()->set_dim_param(h);
    s->add_dim()->set_dim_param(w);
  }
  SafeTensors st_;
  onnx::ModelProto model_;
  onnx::GraphProto* g_ = nullptr;
};

}  // namespace

void export_onnx(nn::EventBranch& net, const std::string& path) {
  SafeTensors st;
  net.state_dict(st);
  GraphBuilder b("evnexus_event_branch", st);
  b.input("input", net.options().in_channels);
  std::string x = "input";
  const char* layers[4] = {"l1", "l2", "l3", "l4"};
  for (int l = 0; l < 4; ++l) {
    if (l) x = b.pool(x);
    for (int k = 0; k < 2; ++k) {
      const std::string p = std::string("backbone.") + layers[l] + "." + std::to_string(k);
      x = b.bn(b.relu(b.conv(x, p + ".0", 3, p + "_conv")), p + ".2", l == 3 && k == 1 ? "features" : p + "_bn");
    }
  }
  const std::string d = b.bn(b.relu(b.conv(x, "detector_head._detH1.0", 3, "det1_conv")), "detector_head._detH1.2", "det1");
  b.bn(b.conv(d, "detector_head._detH2.0", 1, "det2_conv"), "detector_head._detH2.1", "logits");
  const std::string e = b.bn(b.relu(b.conv(x, "descriptor_head._desH1.0", 3, "des1_conv")), "descriptor_head._desH1.2", "des1");
  b.bn(b.conv(e, "descriptor_head._desH2.0", 1, "des2_conv"), "descriptor_head._desH2.1", "descriptors");
  b.output("features", 128);
  b.output("logits", 65);
  b.output("descriptors", 256);
  b.save(path);
}

void export_onnx(nn::SuperPoint& net, const std::string& path) {
  SafeTensors st;
  net.state_dict(st);
  GraphBuilder b("evnexus_superpoint", st);
  b.input("input", 1);
  std::string x = "input";
  const char* names[8] = {"conv1a", "conv1b", "conv2a", "conv2b", "conv3a", "conv3b", "conv4a", "conv4b"};
  for (int i = 0; i < 8; ++i) {
    if (i == 2 || i == 4 || i == 6) x = b.pool(x);
    x = b.conv(x, names[i], 3, std::string(names[i]) + "_conv");
    x = i == 7 ? b.node("Relu", {x}, "features") : b.relu(x);
  }
  b.conv(b.relu(b.conv(x, "convPa", 3, "convPa_conv")), "convPb", 1, "logits");
  b.conv(b.relu(b.conv(x, "convDa", 3, "convDa_conv")), "convDb", 1, "descriptors");
  b.output("features", 128);
  b.output("logits", 65);
  b.output("descriptors", 256);
  b.save(path);
}

}  // namespace evn::tools
