#pragma once
// PyTorch checkpoints, read without Python and without executing anything: the zip format
// (torch >= 1.6: <root>/data.pkl + <root>/data/<key> storages) and the legacy format (torch < 1.6,
// e.g. the original superpoint_v1.pth of 2018: magic, protocol and sys-info pickles, the object
// pickle, the storage-key list, then raw storages). A restricted unpickler accepts only what a
// state_dict needs (collections.OrderedDict, torch._utils._rebuild_tensor_v2 / _rebuild_parameter,
// torch.*Storage) and rejects any other global by name.
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace evn {

struct PthTensor {
  std::string name, dtype;       // dtype: F32, F64, F16, BF16, I64, I32, I16, I8, U8, BOOL
  std::vector<int64_t> shape;
  std::vector<float> values;     // floating dtypes, converted to float32, C order
  std::vector<int64_t> ints;     // integer dtypes, C order
  int64_t numel() const;
};

struct PthFile {
  std::string path, format;          // "zip" or "legacy"
  std::vector<PthTensor> tensors;    // in state_dict order
  std::string git_blob_id;           // sha1 of "blob <size>\0" + bytes, as `git hash-object` prints
  bool original_superpoint = false;  // the MagicLeap superpoint_v1.pth (blob 107a444c...)
  const PthTensor* find(const std::string& name) const;
};

PthFile load_pth(const std::string& path);
PthFile parse_pth(const uint8_t* data, size_t size, const std::string& path);  // for the fuzzer
std::string git_blob_id(const uint8_t* data, size_t size);
inline constexpr const char* kSuperPointV1BlobId = "107a444ca318d487390137d619d49f2f0a3b1ad8";

}  // namespace evn
