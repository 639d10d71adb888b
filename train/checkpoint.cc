#include "train/checkpoint.h"

#include "core/sha1.h"

namespace evn::train {

void save_checkpoint(const std::string& path, const TrainState& s,
                     const std::map<std::string, std::string>& metadata) {
  if (!s.model || !s.optimizer || !s.rng) fail("save_checkpoint", path, ": model, optimizer and rng are required");
  SafeTensors st;
  s.model->state_dict(st, "model.");
  s.optimizer->save_state(st, "optim.");
  if (s.ema_teacher) s.ema_teacher->state_dict(st, "ema.");
  const auto r = s.rng->state();
  TensorT<int64_t> rt({6});
  for (int i = 0; i < 6; ++i) rt[i] = static_cast<int64_t>(r[static_cast<size_t>(i)]);
  st.put_i64("rng", rt);
  TensorT<int64_t> step({1});
  step[0] = s.step;
  st.put_i64("step", step);
  st.metadata() = metadata;
  st.metadata()["format"] = "evnexus-checkpoint-v1";
  st.metadata()["evnexus_version"] = evnexus_version();
  if (auto r = metadata.find("recipe"); r != metadata.end()) st.metadata()["recipe_sha1"] = sha1_hex(r->second);
  st.save(path);
}

long load_checkpoint(const std::string& path, TrainState& s, std::map<std::string, std::string>* metadata) {
  SafeTensors st = SafeTensors::load(path);
  if (metadata) *metadata = st.metadata();
  try {
    auto it = st.metadata().find("format");
    if (it == st.metadata().end() || it->second != "evnexus-checkpoint-v1")
      fail("load_checkpoint", "metadata 'format' is not evnexus-checkpoint-v1");
    s.model->load_state_dict(st, "model.");
    s.optimizer->load_state(st, "optim.");
    if (s.ema_teacher) s.ema_teacher->load_state_dict(st, "ema.");
    TensorT<int64_t> rt = st.get_i64("rng");
    if (rt.numel() != 6) fail("load_checkpoint", "'rng' has ", rt.numel(), " words, expected 6");
    std::array<uint64_t, 6> r;
    for (int i = 0; i < 6; ++i) r[static_cast<size_t>(i)] = static_cast<uint64_t>(rt[i]);
    s.rng->set_state(r);
    s.step = static_cast<long>(st.get_i64("step")[0]);
  } catch (const Error& e) {
    throw Error(std::string(e.what()) + " (checkpoint " + path + ")");
  }
  return s.step;
}

}  // namespace evn::train
