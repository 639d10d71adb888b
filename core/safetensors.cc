#include "core/safetensors.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <nlohmann/json.hpp>

#include "core/file_io.h"

namespace evn {

const char* dtype_name(DType d) {
  switch (d) {
    case DType::kF32: return "F32";
    case DType::kF16: return "F16";
    case DType::kBF16: return "BF16";
    case DType::kI64: return "I64";
  }
  return "?";
}

size_t dtype_size(DType d) {
  switch (d) {
    case DType::kF32: return 4;
    case DType::kF16: return 2;
    case DType::kBF16: return 2;
    case DType::kI64: return 8;
  }
  return 0;
}

uint16_t float_to_half(float f) {
  uint32_t x;
  std::memcpy(&x, &f, 4);
  const uint32_t sign = (x >> 16) & 0x8000u;
  const uint32_t absx = x & 0x7fffffffu;
  if (absx >= 0x7f800000u) return static_cast<uint16_t>(sign | (absx > 0x7f800000u ? 0x7e00u : 0x7c00u));
  if (absx >= 0x477ff000u) return static_cast<uint16_t>(sign | 0x7c00u);  // overflow -> inf
  if (absx < 0x38800000u) {  // subnormal half (or zero)
    float af;
    std::memcpy(&af, &absx, 4);
    // 2^-24 is the half subnormal step; rint does round-to-nearest-even.
    return static_cast<uint16_t>(sign | static_cast<uint32_t>(std::nearbyint(af * 16777216.0f)));
  }
  uint32_t mant = absx & 0x7fffffu;
  uint32_t exp = (absx >> 23) - 127 + 15;
  uint32_t h = (exp << 10) | (mant >> 13);
  const uint32_t rest = mant & 0x1fffu;
  if (rest > 0x1000u || (rest == 0x1000u && (h & 1u))) ++h;  // carries into the exponent correctly
  return static_cast<uint16_t>(sign | h);
}

float half_to_float(uint16_t h) {
  const uint32_t sign = (h & 0x8000u) << 16;
  const uint32_t exp = (h >> 10) & 0x1fu, mant = h & 0x3ffu;
  uint32_t x;
  if (exp == 0) {
    float f = std::ldexp(static_cast<float>(mant), -24);
    std::memcpy(&x, &f, 4);
    x |= sign;
  } else if (exp == 31) {
    x = sign | 0x7f800000u | (mant << 13);
  } else {
    x = sign | ((exp - 15 + 127) << 23) | (mant << 13);
  }
  float f;
  std::memcpy(&f, &x, 4);
  return f;
}

uint16_t float_to_bfloat16(float f) {
  uint32_t x;
  std::memcpy(&x, &f, 4);
  if ((x & 0x7fffffffu) > 0x7f800000u) return static_cast<uint16_t>((x >> 16) | 0x40u);  // nan
  x += 0x7fffu + ((x >> 16) & 1u);
  return static_cast<uint16_t>(x >> 16);
}

float bfloat16_to_float(uint16_t b) {
  uint32_t x = static_cast<uint32_t>(b) << 16;
  float f;
  std::memcpy(&f, &x, 4);
  return f;
}

void SafeTensors::put(const std::string& name, const Tensor& x, DType as) {
  if (name.empty() || name == "__metadata__") fail("safetensors", "invalid tensor name '", name, "'");
  if (as == DType::kI64) fail("safetensors", "put(", name, "): use put_i64 for I64");
  Entry e{as, x.shape(), {}};
  e.bytes.resize(static_cast<size_t>(x.numel()) * dtype_size(as));
  if (e.bytes.empty()) {
    // nothing to copy (memcpy with a null pointer is undefined even for 0 bytes)
  } else if (as == DType::kF32) {
    std::memcpy(e.bytes.data(), x.data(), e.bytes.size());
  } else {
    auto* out = reinterpret_cast<uint16_t*>(e.bytes.data());
    for (int64_t i = 0; i < x.numel(); ++i)
      out[i] = as == DType::kF16 ? float_to_half(x[i]) : float_to_bfloat16(x[i]);
  }
  entries_[name] = std::move(e);
}

void SafeTensors::put_i64(const std::string& name, const TensorT<int64_t>& x) {
  Entry e{DType::kI64, x.shape(), {}};
  e.bytes.resize(static_cast<size_t>(x.numel()) * 8);
  if (!e.bytes.empty()) std::memcpy(e.bytes.data(), x.data(), e.bytes.size());
  entries_[name] = std::move(e);
}

const SafeTensors::Entry& SafeTensors::entry(const std::string& name) const {
  auto it = entries_.find(name);
  if (it == entries_.end()) fail("safetensors", "no tensor named '", name, "'");
  return it->second;
}

Tensor SafeTensors::get(const std::string& name) const {
  const Entry& e = entry(name);
  Tensor t = Tensor::empty(e.shape);
  const int64_t n = t.numel();
  switch (e.dtype) {
    case DType::kF32:
      if (n) std::memcpy(t.data(), e.bytes.data(), static_cast<size_t>(n) * 4);
      break;
    case DType::kF16:
    case DType::kBF16: {
      const auto* in = reinterpret_cast<const uint16_t*>(e.bytes.data());
      for (int64_t i = 0; i < n; ++i)
        t[i] = e.dtype == DType::kF16 ? half_to_float(in[i]) : bfloat16_to_float(in[i]);
      break;
    }
    case DType::kI64: fail("safetensors", "tensor '", name, "' is I64, expected a float dtype");
  }
  return t;
}

TensorT<int64_t> SafeTensors::get_i64(const std::string& name) const {
  const Entry& e = entry(name);
  if (e.dtype != DType::kI64)
    fail("safetensors", "tensor '", name, "' is ", dtype_name(e.dtype), ", expected I64");
  TensorT<int64_t> t = TensorT<int64_t>::empty(e.shape);
  if (!e.bytes.empty()) std::memcpy(t.data(), e.bytes.data(), e.bytes.size());
  return t;
}

std::vector<std::string> SafeTensors::names() const {
  std::vector<std::string> r;
  for (const auto& [k, v] : entries_) r.push_back(k);
  return r;
}

std::vector<uint8_t> SafeTensors::serialize() const {
  nlohmann::ordered_json h = nlohmann::ordered_json::object();
  if (!metadata_.empty()) {
    nlohmann::ordered_json m = nlohmann::ordered_json::object();
    for (const auto& [k, v] : metadata_) m[k] = v;
    h["__metadata__"] = m;
  }
  uint64_t off = 0;
  for (const auto& [name, e] : entries_) {
    h[name] = {{"dtype", dtype_name(e.dtype)},
               {"shape", e.shape},
               {"data_offsets", {off, off + e.bytes.size()}}};
    off += e.bytes.size();
  }
  std::string js = h.dump();
  while (js.size() % 8) js.push_back(' ');
  std::vector<uint8_t> out(8 + js.size() + off);
  const uint64_t hl = js.size();
  for (int i = 0; i < 8; ++i) out[static_cast<size_t>(i)] = static_cast<uint8_t>(hl >> (8 * i));
  std::memcpy(out.data() + 8, js.data(), js.size());
  size_t pos = 8 + js.size();
  for (const auto& [name, e] : entries_) {
    if (!e.bytes.empty()) std::memcpy(out.data() + pos, e.bytes.data(), e.bytes.size());
    pos += e.bytes.size();
  }
  return out;
}

void SafeTensors::save(const std::string& path) const {
  const auto bytes = serialize();
  write_file_atomic(path, bytes.data(), bytes.size());
}

SafeTensors SafeTensors::parse(const uint8_t* data, size_t size, const std::string& src) {
  const char* op = "safetensors";
  if (size < 8) fail(op, src, ": file is ", size, " bytes, shorter than the 8-byte header length");
  uint64_t hl = 0;
  for (int i = 0; i < 8; ++i) hl |= static_cast<uint64_t>(data[i]) << (8 * i);
  if (hl > size - 8 || hl > (100u << 20))
    fail(op, src, ": header length ", hl, " exceeds the file size ", size, " (or 100 MiB)");
  const uint64_t data_size = size - 8 - hl;
  nlohmann::json h;
  try {
    h = nlohmann::json::parse(reinterpret_cast<const char*>(data) + 8,
                              reinterpret_cast<const char*>(data) + 8 + hl);
  } catch (const std::exception& e) {
    fail(op, src, ": header is not valid JSON: ", e.what());
  }
  if (!h.is_object()) fail(op, src, ": header is not a JSON object");
  SafeTensors st;
  std::vector<std::pair<uint64_t, uint64_t>> ranges;
  for (auto it = h.begin(); it != h.end(); ++it) {
    const std::string& name = it.key();
    const auto& v = it.value();
    if (name == "__metadata__") {
      if (!v.is_object()) fail(op, src, ": __metadata__ is not an object");
      for (auto m = v.begin(); m != v.end(); ++m) {
        if (!m.value().is_string()) fail(op, src, ": __metadata__ value for '", m.key(), "' is not a string");
        st.metadata_[m.key()] = m.value().get<std::string>();
      }
      continue;
    }
    if (!v.is_object() || !v.contains("dtype") || !v.contains("shape") || !v.contains("data_offsets"))
      fail(op, src, ": tensor '", name, "' lacks dtype, shape or data_offsets");
    const auto& dt = v["dtype"];
    if (!dt.is_string()) fail(op, src, ": tensor '", name, "' dtype is not a string");
    const std::string d = dt.get<std::string>();
    DType dtype;
    if (d == "F32") dtype = DType::kF32;
    else if (d == "F16") dtype = DType::kF16;
    else if (d == "BF16") dtype = DType::kBF16;
    else if (d == "I64") dtype = DType::kI64;
    else fail(op, src, ": tensor '", name, "' has unsupported dtype '", d, "' (F32, F16, BF16, I64)");
    Shape shape;
    uint64_t numel = 1;
    if (!v["shape"].is_array()) fail(op, src, ": tensor '", name, "' shape is not an array");
    for (const auto& s : v["shape"]) {
      if (!s.is_number_unsigned()) fail(op, src, ": tensor '", name, "' has a non-integer or negative dimension");
      const uint64_t dim = s.get<uint64_t>();
      if (dim > 0 && numel > (uint64_t(1) << 40) / dim)
        fail(op, src, ": tensor '", name, "' shape is absurdly large");
      numel *= dim;
      shape.push_back(static_cast<int64_t>(dim));
    }
    const auto& offs = v["data_offsets"];
    if (!offs.is_array() || offs.size() != 2 || !offs[0].is_number_unsigned() || !offs[1].is_number_unsigned())
      fail(op, src, ": tensor '", name, "' data_offsets must be two unsigned integers");
    const uint64_t b = offs[0].get<uint64_t>(), e = offs[1].get<uint64_t>();
    if (b > e || e > data_size)
      fail(op, src, ": tensor '", name, "' data_offsets [", b, ", ", e, ") outside the data section of ",
           data_size, " bytes");
    if (e - b != numel * dtype_size(dtype))
      fail(op, src, ": tensor '", name, "' has ", e - b, " bytes, but ", d, " ", shape_str(shape),
           " needs ", numel * dtype_size(dtype));
    ranges.emplace_back(b, e);
    Entry en{dtype, shape, std::vector<uint8_t>(data + 8 + hl + b, data + 8 + hl + e)};
    st.entries_[name] = std::move(en);
  }
  std::sort(ranges.begin(), ranges.end());
  uint64_t cursor = 0;
  for (const auto& [b, e] : ranges) {
    if (b < cursor) fail(op, src, ": tensor data ranges overlap at byte ", b);
    if (b > cursor) fail(op, src, ": hole in the data section at bytes [", cursor, ", ", b, ")");
    cursor = e;
  }
  if (cursor != data_size)
    fail(op, src, ": data section has ", data_size, " bytes, tensors cover ", cursor);
  return st;
}

SafeTensors SafeTensors::load(const std::string& path) {
  const auto buf = read_file(path);
  return parse(reinterpret_cast<const uint8_t*>(buf.data()), buf.size(), path);
}

}  // namespace evn
