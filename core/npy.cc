#include <fstream>
#include "core/npy.h"

#include <cstring>
#include <sstream>

#include "core/file_io.h"

namespace evn {

int64_t NpyArray::count() const {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

const NpyField* NpyArray::field(const std::string& name) const {
  for (const auto& f : fields)
    if (f.name == name) return &f;
  return nullptr;
}

size_t npy_type_size(const std::string& t) {
  if (t.size() >= 3 && t.size() <= 8 && t[0] == '|' && t[1] == 'V' &&
      t.find_first_not_of("0123456789", 2) == std::string::npos)
    return static_cast<size_t>(std::stoul(t.substr(2)));  // padding bytes (at most 6 digits: no overflow)
  if (t.size() < 3 || (t[0] != '<' && t[0] != '|' && t[0] != '=' && t[0] != '>'))
    fail("npy", "unsupported type '", t, "'");
  if (t[0] == '>' && t.substr(1) != "u1" && t.substr(1) != "i1" && t.substr(1) != "b1")
    fail("npy", "big-endian type '", t, "' is not supported");
  const char k = t[1];
  size_t n = 0;
  for (size_t i = 2; i < t.size(); ++i) {
    if (t[i] < '0' || t[i] > '9' || n > 1000) fail("npy", "unsupported type '", t, "'");
    n = n * 10 + static_cast<size_t>(t[i] - '0');
  }
  if ((k == 'f' && (n == 4 || n == 8)) || ((k == 'i' || k == 'u') && (n == 1 || n == 2 || n == 4 || n == 8)) ||
      (k == 'b' && n == 1))
    return n;
  fail("npy", "unsupported type '", t, "' (need f4/f8, i1..i8, u1..u8, b1)");
}

namespace {

template <class T>
T load_le(const uint8_t* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

double read_scalar(const uint8_t* p, char k, size_t n, const std::string& t) {
  if (k == 'V') fail("npy", "cannot read a value from padding field type '", t, "'");
  if (k == 'f') return n == 4 ? load_le<float>(p) : load_le<double>(p);
  if (k == 'u' || k == 'b') {
    switch (n) {
      case 1: return p[0];
      case 2: return load_le<uint16_t>(p);
      case 4: return load_le<uint32_t>(p);
      default: return static_cast<double>(load_le<uint64_t>(p));
    }
  }
  switch (n) {
    case 1: return static_cast<int8_t>(p[0]);
    case 2: return load_le<int16_t>(p);
    case 4: return load_le<int32_t>(p);
    default: return static_cast<double>(load_le<int64_t>(p));
  }
}

int64_t read_int(const uint8_t* p, char k, size_t n, const std::string& t) {
  if (k == 'V') fail("npy", "cannot read a value from padding field type '", t, "'");
  if (k == 'f') return static_cast<int64_t>(n == 4 ? load_le<float>(p) : load_le<double>(p));
  if (k == 'u' || k == 'b') {
    switch (n) {
      case 1: return p[0];
      case 2: return load_le<uint16_t>(p);
      case 4: return load_le<uint32_t>(p);
      default: return static_cast<int64_t>(load_le<uint64_t>(p));
    }
  }
  switch (n) {
    case 1: return static_cast<int8_t>(p[0]);
    case 2: return load_le<int16_t>(p);
    case 4: return load_le<int32_t>(p);
    default: return load_le<int64_t>(p);
  }
}

// A tiny parser for the header dict: strings in quotes, tuples, lists of tuples, True/False.
struct HeaderParser {
  const std::string& s;
  const std::string& src;
  size_t i = 0;
  void ws() { while (i < s.size() && (s[i] == ' ' || s[i] == '\n' || s[i] == '\t')) ++i; }
  [[noreturn]] void bad(const char* what) { fail("npy", src, ": header ", what, " at character ", i, " in ", s); }
  void expect(char c) {
    ws();
    if (i >= s.size() || s[i] != c) bad("syntax error");
    ++i;
  }
  bool peek(char c) {
    ws();
    return i < s.size() && s[i] == c;
  }
  std::string str() {
    ws();
    if (i >= s.size() || (s[i] != '\'' && s[i] != '"')) bad("expected a string");
    const char q = s[i++];
    const size_t e = s.find(q, i);
    if (e == std::string::npos) bad("unterminated string");
    std::string r = s.substr(i, e - i);
    i = e + 1;
    return r;
  }
  int64_t integer() {
    ws();
    size_t b = i;
    while (i < s.size() && isdigit(static_cast<unsigned char>(s[i]))) ++i;
    if (b == i) bad("expected an integer");
    if (i - b > 15) bad("integer too large");
    return std::stoll(s.substr(b, i - b));
  }
  bool boolean() {
    ws();
    if (s.compare(i, 4, "True") == 0) { i += 4; return true; }
    if (s.compare(i, 5, "False") == 0) { i += 5; return false; }
    bad("expected True or False");
  }
};

}  // namespace

double NpyArray::get_double(int64_t i, const NpyField* f) const {
  const uint8_t* p = data.data() + static_cast<size_t>(i) * item_size + (f ? f->offset : 0);
  return f ? read_scalar(p, f->type[1], f->size, f->type) : read_scalar(p, descr[1], item_size, descr);
}

int64_t NpyArray::get_int(int64_t i, const NpyField* f) const {
  const uint8_t* p = data.data() + static_cast<size_t>(i) * item_size + (f ? f->offset : 0);
  return f ? read_int(p, f->type[1], f->size, f->type) : read_int(p, descr[1], item_size, descr);
}

namespace {
// The header of a .npy image of `size` bytes (only the header needs to be present in d): the
// array without its data; *data_offset and *data_bytes say where the data lies.
NpyArray parse_header(const uint8_t* d, size_t size, const std::string& src, size_t* data_offset, uint64_t* data_bytes);
}  // namespace

NpyArray npy_parse(const uint8_t* d, size_t size, const std::string& src) {
  size_t off;
  uint64_t bytes;
  NpyArray a = parse_header(d, size, src, &off, &bytes);
  a.data.assign(d + off, d + off + bytes);
  return a;
}

namespace {
NpyArray parse_header(const uint8_t* d, size_t size, const std::string& src, size_t* data_offset, uint64_t* data_bytes) {
  if (size < 10 || std::memcmp(d, "\x93NUMPY", 6) != 0) fail("npy", src, ": not a .npy file (bad magic)");
  const int major = d[6];
  size_t hl, off;
  if (major == 1) {
    hl = load_le<uint16_t>(d + 8);
    off = 10;
  } else if (major == 2 || major == 3) {
    if (size < 12) fail("npy", src, ": truncated header");
    hl = load_le<uint32_t>(d + 8);
    off = 12;
  } else {
    fail("npy", src, ": unsupported format version ", major);
  }
  if (off + hl > size) fail("npy", src, ": header length ", hl, " exceeds the file size ", size);
  const std::string h(reinterpret_cast<const char*>(d + off), hl);
  HeaderParser p{h, src};
  NpyArray a;
  bool fortran = false, have_descr = false, have_shape = false;
  p.expect('{');
  while (!p.peek('}')) {
    const std::string key = p.str();
    p.expect(':');
    if (key == "descr") {
      have_descr = true;
      if (p.peek('[')) {
        p.expect('[');
        size_t offset = 0;
        while (!p.peek(']')) {
          p.expect('(');
          NpyField f;
          f.name = p.str();
          p.expect(',');
          f.type = p.str();
          if (p.peek(',')) { p.expect(','); p.bad("sub-array fields are not supported"); }
          p.expect(')');
          f.size = npy_type_size(f.type);
          f.offset = offset;
          offset += f.size;
          a.fields.push_back(f);
          if (p.peek(',')) p.expect(',');
        }
        p.expect(']');
        a.item_size = offset;
      } else {
        a.descr = p.str();
        a.item_size = npy_type_size(a.descr);
      }
    } else if (key == "fortran_order") {
      fortran = p.boolean();
    } else if (key == "shape") {
      have_shape = true;
      p.expect('(');
      while (!p.peek(')')) {
        a.shape.push_back(p.integer());
        if (p.peek(',')) p.expect(',');
      }
      p.expect(')');
    } else {
      p.bad("has an unknown key");
    }
    if (p.peek(',')) p.expect(',');
  }
  if (!have_descr || !have_shape) fail("npy", src, ": header lacks 'descr' or 'shape': ", h);
  if (fortran && a.shape.size() > 1) fail("npy", src, ": Fortran-order arrays are not supported");
  const uint64_t bytes = static_cast<uint64_t>(a.count()) * a.item_size;
  if (off + hl + bytes > size)
    fail("npy", src, ": data section has ", size - off - hl, " bytes, shape needs ", bytes);
  *data_offset = off + hl;
  *data_bytes = bytes;
  return a;
}
}  // namespace

// Reads the header, then the data straight into the array (one copy of a multi-GB file, not two).
NpyArray npy_load(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) fail("npy", path, ": cannot open");
  f.seekg(0, std::ios::end);
  const uint64_t size = static_cast<uint64_t>(f.tellg());
  f.seekg(0);
  std::vector<uint8_t> head(static_cast<size_t>(std::min<uint64_t>(size, 12)));
  f.read(reinterpret_cast<char*>(head.data()), static_cast<std::streamsize>(head.size()));
  // Header length: u16 at 8 (version 1) or u32 at 8 (versions 2, 3); parse_header checks the rest.
  uint64_t need = head.size();
  if (head.size() >= 10 && std::memcmp(head.data(), "\x93NUMPY", 6) == 0) {
    uint32_t hl = 0;
    if (head[6] == 1) hl = static_cast<uint32_t>(head[8] | (head[9] << 8)), need = 10 + uint64_t{hl};
    else if (head.size() >= 12) std::memcpy(&hl, &head[8], 4), need = 12 + uint64_t{hl};
  }
  need = std::min(need, size);
  head.resize(static_cast<size_t>(need));
  f.seekg(0);
  f.read(reinterpret_cast<char*>(head.data()), static_cast<std::streamsize>(need));
  size_t off;
  uint64_t bytes;
  NpyArray a = parse_header(head.data(), static_cast<size_t>(size), path, &off, &bytes);
  a.data.resize(static_cast<size_t>(bytes));
  f.seekg(static_cast<std::streamoff>(off));
  f.read(reinterpret_cast<char*>(a.data.data()), static_cast<std::streamsize>(bytes));
  if (static_cast<uint64_t>(f.gcount()) != bytes) fail("npy", path, ": read ", f.gcount(), " of ", bytes, " data bytes");
  return a;
}

namespace {
void write_npy(const std::string& path, const std::string& descr, const std::vector<int64_t>& shape,
               const uint8_t* data, size_t bytes) {
  std::ostringstream h;
  h << "{'descr': " << descr << ", 'fortran_order': False, 'shape': (";
  for (size_t i = 0; i < shape.size(); ++i) h << shape[i] << (shape.size() == 1 || i + 1 < shape.size() ? "," : "");
  h << "), }";
  std::string hs = h.str();
  const size_t total = 10 + hs.size() + 1;
  hs.append((64 - total % 64) % 64, ' ');
  hs.push_back('\n');
  std::vector<uint8_t> out(10 + hs.size() + bytes);
  std::memcpy(out.data(), "\x93NUMPY\x01\x00", 8);
  const uint16_t hl = static_cast<uint16_t>(hs.size());
  std::memcpy(out.data() + 8, &hl, 2);
  std::memcpy(out.data() + 10, hs.data(), hs.size());
  if (bytes) std::memcpy(out.data() + 10 + hs.size(), data, bytes);
  write_file_atomic(path, out.data(), out.size());
}
}  // namespace

void npy_save(const std::string& path, const Tensor& t) {
  write_npy(path, "'<f4'", t.shape(), reinterpret_cast<const uint8_t*>(t.data()),
            static_cast<size_t>(t.numel()) * 4);
}

void npy_save(const std::string& path, const NpyArray& a) {
  std::string descr;
  if (a.fields.empty()) {
    descr = "'" + a.descr + "'";
  } else {
    descr = "[";
    for (size_t i = 0; i < a.fields.size(); ++i)
      descr += (i ? ", " : "") + std::string("('") + a.fields[i].name + "', '" + a.fields[i].type + "')";
    descr += "]";
  }
  write_npy(path, descr, a.shape, a.data.data(), a.data.size());
}

}  // namespace evn
