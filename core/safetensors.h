#pragma once
// safetensors (https://github.com/huggingface/safetensors): u64 LE header length, JSON header
// {name: {dtype, shape, data_offsets: [begin, end)}, "__metadata__": {str: str}}, then the data.
// Reading checks every offset against the file, the byte count against dtype x shape, overlaps
// and holes. Writing is atomic and pads the header to 8 bytes.
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "core/tensor.h"

namespace evn {

enum class DType { kF32, kF16, kBF16, kI64 };
const char* dtype_name(DType d);
size_t dtype_size(DType d);

uint16_t float_to_half(float f);      // round to nearest even, inf/nan kept
float half_to_float(uint16_t h);
uint16_t float_to_bfloat16(float f);  // round to nearest even
float bfloat16_to_float(uint16_t b);

class SafeTensors {
 public:
  struct Entry {
    DType dtype;
    Shape shape;
    std::vector<uint8_t> bytes;
  };

  // Stores x as `as` (F32, F16 or BF16).
  void put(const std::string& name, const Tensor& x, DType as = DType::kF32);
  void put_i64(const std::string& name, const TensorT<int64_t>& x);
  bool has(const std::string& name) const { return entries_.count(name) != 0; }
  const Entry& entry(const std::string& name) const;
  // Float tensors of any float dtype, converted to float32; throws naming the key when absent.
  Tensor get(const std::string& name) const;
  TensorT<int64_t> get_i64(const std::string& name) const;
  std::vector<std::string> names() const;  // sorted

  std::map<std::string, std::string>& metadata() { return metadata_; }
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

  std::vector<uint8_t> serialize() const;
  void save(const std::string& path) const;  // atomic
  static SafeTensors parse(const uint8_t* data, size_t size, const std::string& source);
  static SafeTensors load(const std::string& path);

 private:
  std::map<std::string, Entry> entries_;
  std::map<std::string, std::string> metadata_;
};

}  // namespace evn
