#pragma once
// NumPy .npy (format versions 1.0, 2.0, 3.0): '\x93NUMPY', version, header length (u16 in v1,
// u32 in v2/3), a Python-dict header {'descr', 'fortran_order', 'shape'} padded to 64 bytes.
// Plain little-endian dtypes and structured dtypes (list of (name, type) fields, '|Vn' padding
// allowed) are supported.
#include <cstdint>
#include <string>
#include <vector>

#include "core/tensor.h"

namespace evn {

struct NpyField {
  std::string name;
  std::string type;  // numpy type string, e.g. "<i8", "|u1", "<f4"
  size_t offset = 0, size = 0;
};

struct NpyArray {
  std::vector<int64_t> shape;
  std::string descr;             // plain type string, or empty for a structured dtype
  std::vector<NpyField> fields;  // structured dtype fields (empty for plain)
  size_t item_size = 0;
  std::vector<uint8_t> data;     // C order, item_size bytes per element
  int64_t count() const;
  const NpyField* field(const std::string& name) const;
  // Element i of a field (or of a plain array when field is null), converted to double/int64.
  double get_double(int64_t i, const NpyField* f = nullptr) const;
  int64_t get_int(int64_t i, const NpyField* f = nullptr) const;
};

size_t npy_type_size(const std::string& type);  // throws on unsupported types

NpyArray npy_parse(const uint8_t* data, size_t size, const std::string& source);
NpyArray npy_load(const std::string& path);
// Writes a float32 array with the tensor's shape (atomic).
void npy_save(const std::string& path, const Tensor& t);
// Writes a structured array (atomic); fields must tile item_size.
void npy_save(const std::string& path, const NpyArray& a);

}  // namespace evn
