#include "core/pth.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <cstring>
#include <map>
#include <memory>

#include "core/error.h"
#include "core/sha1.h"
#include "core/file_io.h"
#include "core/zip.h"

namespace evn {

int64_t PthTensor::numel() const {
  int64_t n = 1;
  for (int64_t s : shape) n *= s;
  return n;
}

const PthTensor* PthFile::find(const std::string& name) const {
  for (const PthTensor& t : tensors)
    if (t.name == name) return &t;
  return nullptr;
}

// git's blob id: SHA-1 of "blob <size>\0" followed by the bytes.
std::string git_blob_id(const uint8_t* data, size_t size) {
  Sha1 h;
  h.update("blob " + std::to_string(size) + std::string(1, '\0'));
  h.update(data, size);
  return h.hex();
}

namespace {

// ---- the restricted unpickler ------------------------------------------------------------------
struct Obj;
using P = std::shared_ptr<Obj>;
struct Obj {
  enum Kind { kNone, kBool, kInt, kFloat, kStr, kTuple, kList, kDict, kGlobal, kStorage, kTensor, kMark } kind = kNone;
  int64_t i = 0;
  double f = 0;
  std::string s;                       // str / global "module.name" / storage key
  std::vector<P> items;                // tuple, list; dict as key, value pairs
  std::string dtype;                   // storage element type
  int64_t numel = 0;                   // storage numel
  // tensor: storage key, offset, size, stride
  int64_t offset = 0;
  std::vector<int64_t> size, stride;
};

P make(Obj::Kind k) {
  auto p = std::make_shared<Obj>();
  p->kind = k;
  return p;
}

std::string storage_dtype(const std::string& global, const std::string& path) {
  static const std::map<std::string, std::string> m = {
      {"torch.FloatStorage", "F32"}, {"torch.DoubleStorage", "F64"}, {"torch.HalfStorage", "F16"},
      {"torch.BFloat16Storage", "BF16"}, {"torch.LongStorage", "I64"}, {"torch.IntStorage", "I32"},
      {"torch.ShortStorage", "I16"}, {"torch.CharStorage", "I8"}, {"torch.ByteStorage", "U8"},
      {"torch.BoolStorage", "BOOL"}};
  auto it = m.find(global);
  if (it == m.end()) fail("pth", path, ": unsupported storage type ", global);
  return it->second;
}

size_t dtype_size(const std::string& t) {
  if (t == "F64" || t == "I64") return 8;
  if (t == "F32" || t == "I32") return 4;
  if (t == "F16" || t == "BF16" || t == "I16") return 2;
  return 1;
}

class Unpickler {
 public:
  Unpickler(const uint8_t* d, size_t n, size_t pos, std::string path) : d_(d), n_(n), pos_(pos), path_(std::move(path)) {}
  size_t pos() const { return pos_; }

  P load() {
    stack_.clear();
    memo_.clear();
    for (;;) {
      const size_t at = pos_;
      const uint8_t op = u8();
      switch (op) {
        case 0x80: u8(); break;                                 // PROTO
        case 0x95: take(8); break;                              // FRAME
        case '.': {                                             // STOP
          if (stack_.empty()) bad(at, "STOP on an empty stack");
          return pop();
        }
        case '(': stack_.push_back(make(Obj::kMark)); break;
        case '}': stack_.push_back(make(Obj::kDict)); break;
        case ']': stack_.push_back(make(Obj::kList)); break;
        case ')': stack_.push_back(make(Obj::kTuple)); break;
        case 'N': stack_.push_back(make(Obj::kNone)); break;
        case 0x88: case 0x89: {
          P b = make(Obj::kBool);
          b->i = op == 0x88;
          stack_.push_back(b);
          break;
        }
        case 'J': push_int(static_cast<int32_t>(le(4))); break;
        case 'K': push_int(static_cast<int64_t>(le(1))); break;
        case 'M': push_int(static_cast<int64_t>(le(2))); break;
        case 0x8a: {                                            // LONG1
          const size_t k = u8();
          if (k > 8) {  // big integers (the legacy magic number) keep their raw bytes
            P big = make(Obj::kInt);
            const uint8_t* p = take(k);
            big->s.assign(reinterpret_cast<const char*>(p), k);
            stack_.push_back(big);
            break;
          }
          uint64_t v = le(k);
          if (k > 0 && k < 8 && (v >> (8 * k - 1)) & 1) v |= ~uint64_t{0} << (8 * k);  // sign-extend
          push_int(static_cast<int64_t>(v));
          break;
        }
        case 'G': {                                             // BINFLOAT, big-endian
          uint64_t v = 0;
          for (int k = 0; k < 8; ++k) v = (v << 8) | u8();
          P f = make(Obj::kFloat);
          std::memcpy(&f->f, &v, 8);
          stack_.push_back(f);
          break;
        }
        case 'X': push_str(static_cast<size_t>(le(4))); break;  // BINUNICODE
        case 0x8c: push_str(u8()); break;                       // SHORT_BINUNICODE
        case 'T': push_str(static_cast<size_t>(le(4))); break;  // BINSTRING
        case 'U': push_str(u8()); break;                        // SHORT_BINSTRING
        case 'c': {                                             // GLOBAL "module\nname\n"
          const std::string mod = line(), name = line();
          const std::string g = mod + "." + name;
          static const char* allowed[] = {"collections.OrderedDict", "torch._utils._rebuild_tensor_v2",
                                          "torch._utils._rebuild_parameter"};
          bool ok = g.rfind("torch.", 0) == 0 && g.size() > 13 && g.compare(g.size() - 7, 7, "Storage") == 0;
          for (const char* a : allowed) ok |= g == a;
          if (!ok) bad(at, "refusing global ", g, ": not part of a state_dict (nothing is executed)");
          P p = make(Obj::kGlobal);
          p->s = g;
          stack_.push_back(p);
          break;
        }
        case 'q': memo(u8()); break;                            // BINPUT
        case 'r': memo(static_cast<size_t>(le(4))); break;      // LONG_BINPUT
        case 0x94: memo(memo_.size()); break;                   // MEMOIZE
        case 'h': get(u8(), at); break;                         // BINGET
        case 'j': get(static_cast<size_t>(le(4)), at); break;   // LONG_BINGET
        case 't': {
          P t = make(Obj::kTuple);
          t->items = pop_mark(at);
          stack_.push_back(t);
          break;
        }
        case 0x85: case 0x86: case 0x87: {
          const size_t k = op - 0x84u;
          if (stack_.size() < k) bad(at, "TUPLE", k, " on a short stack");
          P t = make(Obj::kTuple);
          t->items.assign(stack_.end() - static_cast<std::ptrdiff_t>(k), stack_.end());
          stack_.resize(stack_.size() - k);
          stack_.push_back(t);
          break;
        }
        case 'a': {
          P v = pop();
          top(at, Obj::kList)->items.push_back(v);
          break;
        }
        case 'e': {
          auto v = pop_mark(at);
          P l = top(at, Obj::kList);
          l->items.insert(l->items.end(), v.begin(), v.end());
          break;
        }
        case 's': {
          P v = pop(), k = pop();
          P dct = top(at, Obj::kDict);
          dct->items.push_back(k);
          dct->items.push_back(v);
          break;
        }
        case 'u': {
          auto v = pop_mark(at);
          if (v.size() % 2) bad(at, "SETITEMS with an odd number of items");
          P dct = top(at, Obj::kDict);
          dct->items.insert(dct->items.end(), v.begin(), v.end());
          break;
        }
        case 'Q': persistent(pop(), at); break;                 // BINPERSID
        case 'R': {                                             // REDUCE
          P args = pop(), fn = pop();
          stack_.push_back(reduce(fn, args, at));
          break;
        }
        case 'b': pop(); break;  // BUILD: state of OrderedDict (_metadata) or a Parameter: not needed
        default: bad(at, "unsupported pickle opcode 0x", hex(op));
      }
    }
  }

 private:
  const uint8_t* d_;
  size_t n_, pos_;
  std::string path_;
  std::vector<P> stack_;
  std::map<size_t, P> memo_;

  template <class... A>
  [[noreturn]] void bad(size_t at, const A&... a) const {
    fail("pth", path_, ": pickle offset ", at, ": ", a...);
  }
  static std::string hex(unsigned v) {
    char b[8];
    std::snprintf(b, sizeof b, "%02x", v);
    return b;
  }
  const uint8_t* take(size_t k) {
    if (k > n_ - pos_) fail("pth", path_, ": truncated pickle at offset ", pos_, " (", k, " bytes wanted)");
    const uint8_t* p = d_ + pos_;
    pos_ += k;
    return p;
  }
  uint8_t u8() { return *take(1); }
  uint64_t le(size_t k) {
    const uint8_t* p = take(k);
    uint64_t v = 0;
    for (size_t i = 0; i < k; ++i) v |= uint64_t{p[i]} << (8 * i);
    return v;
  }
  std::string line() {
    const size_t start = pos_;
    while (pos_ < n_ && d_[pos_] != '\n') ++pos_;
    if (pos_ >= n_) fail("pth", path_, ": unterminated GLOBAL at offset ", start);
    std::string s(reinterpret_cast<const char*>(d_ + start), pos_ - start);
    ++pos_;
    return s;
  }
  void push_int(int64_t v) {
    P p = make(Obj::kInt);
    p->i = v;
    stack_.push_back(p);
  }
  void push_str(size_t k) {
    const uint8_t* p = take(k);
    P s = make(Obj::kStr);
    s->s.assign(reinterpret_cast<const char*>(p), k);
    stack_.push_back(s);
  }
  P pop() {
    if (stack_.empty()) fail("pth", path_, ": pickle stack underflow at offset ", pos_);
    P p = stack_.back();
    stack_.pop_back();
    return p;
  }
  P top(size_t at, Obj::Kind k) {
    if (stack_.empty() || stack_.back()->kind != k) bad(at, "container opcode on the wrong object");
    return stack_.back();
  }
  std::vector<P> pop_mark(size_t at) {
    size_t m = stack_.size();
    while (m > 0 && stack_[m - 1]->kind != Obj::kMark) --m;
    if (m == 0) bad(at, "no MARK on the stack");
    std::vector<P> v(stack_.begin() + static_cast<std::ptrdiff_t>(m), stack_.end());
    stack_.resize(m - 1);
    return v;
  }
  void memo(size_t k) {
    if (stack_.empty()) fail("pth", path_, ": memo of an empty stack at offset ", pos_);
    memo_[k] = stack_.back();
  }
  void get(size_t k, size_t at) {
    auto it = memo_.find(k);
    if (it == memo_.end()) bad(at, "memo key ", k, " was never stored");
    stack_.push_back(it->second);
  }
  int64_t as_int(const P& p, size_t at, const char* what) const {
    if (p->kind != Obj::kInt) bad(at, what, " is not an integer");
    return p->i;
  }
  // ('storage', <Storage global>, key, location, numel[, view_metadata])
  void persistent(const P& pid, size_t at) {
    if (pid->kind != Obj::kTuple || pid->items.size() < 5 || pid->items[0]->kind != Obj::kStr ||
        pid->items[0]->s != "storage" || pid->items[1]->kind != Obj::kGlobal || pid->items[2]->kind != Obj::kStr)
      bad(at, "persistent id is not ('storage', type, key, location, numel)");
    if (pid->items.size() > 5 && pid->items[5]->kind != Obj::kNone) bad(at, "storage views are not supported");
    P s = make(Obj::kStorage);
    s->dtype = storage_dtype(pid->items[1]->s, path_);
    s->s = pid->items[2]->s;
    s->numel = as_int(pid->items[4], at, "storage numel");
    stack_.push_back(s);
  }
  P reduce(const P& fn, const P& args, size_t at) {
    if (fn->kind != Obj::kGlobal || args->kind != Obj::kTuple) bad(at, "REDUCE of something other than a global");
    if (fn->s == "collections.OrderedDict") {
      if (!args->items.empty()) bad(at, "OrderedDict with arguments");
      return make(Obj::kDict);
    }
    if (fn->s == "torch._utils._rebuild_parameter") {
      if (args->items.empty() || args->items[0]->kind != Obj::kTensor) bad(at, "_rebuild_parameter without a tensor");
      return args->items[0];
    }
    if (fn->s == "torch._utils._rebuild_tensor_v2") {
      const auto& a = args->items;
      if (a.size() < 4 || a[0]->kind != Obj::kStorage || a[2]->kind != Obj::kTuple || a[3]->kind != Obj::kTuple)
        bad(at, "_rebuild_tensor_v2 arguments are not (storage, offset, size, stride, ...)");
      P t = make(Obj::kTensor);
      t->s = a[0]->s;
      t->dtype = a[0]->dtype;
      t->numel = a[0]->numel;
      t->offset = as_int(a[1], at, "storage offset");
      for (const P& v : a[2]->items) t->size.push_back(as_int(v, at, "size"));
      for (const P& v : a[3]->items) t->stride.push_back(as_int(v, at, "stride"));
      if (t->size.size() != t->stride.size()) bad(at, "size and stride ranks differ");
      return t;
    }
    bad(at, "refusing to call ", fn->s);
  }
};

float half_to_float(uint16_t h) {
  const uint32_t s = (h >> 15) & 1, e = (h >> 10) & 0x1F, m = h & 0x3FF;
  float v;
  if (e == 0) v = std::ldexp(static_cast<float>(m), -24);
  else if (e == 31) v = m ? NAN : INFINITY;
  else v = std::ldexp(static_cast<float>(m | 0x400), static_cast<int>(e) - 25);
  return s ? -v : v;
}

// Gathers a strided view of a storage into a C-order tensor.
PthTensor materialise(const std::string& name, const Obj& t, const std::vector<uint8_t>& st, const std::string& path) {
  PthTensor out;
  out.name = name;
  out.dtype = t.dtype;
  out.shape = t.size;
  const size_t es = dtype_size(t.dtype);
  if (st.size() < static_cast<size_t>(t.numel) * es)
    fail("pth", path, ": storage '", t.s, "' of '", name, "' holds ", st.size(), " bytes, ", t.numel, " elements of ", es,
         " bytes expected");
  const int64_t n = out.numel();
  int64_t maxoff = t.offset;
  for (size_t k = 0; k < t.size.size(); ++k) {
    if (t.size[k] < 0 || t.stride[k] < 0) fail("pth", path, ": '", name, "' has a negative size or stride");
    if (t.size[k] > 0) maxoff += (t.size[k] - 1) * t.stride[k];
  }
  if (n > 0 && (t.offset < 0 || maxoff >= t.numel))
    fail("pth", path, ": '", name, "' reaches element ", maxoff, " of a storage of ", t.numel);
  const bool is_float = t.dtype[0] == 'F' || t.dtype == "BF16";
  if (is_float) out.values.resize(static_cast<size_t>(n));
  else out.ints.resize(static_cast<size_t>(n));
  std::vector<int64_t> idx(t.size.size(), 0);
  for (int64_t i = 0; i < n; ++i) {
    int64_t off = t.offset;
    for (size_t k = 0; k < idx.size(); ++k) off += idx[k] * t.stride[k];
    const uint8_t* p = st.data() + static_cast<size_t>(off) * es;
    if (t.dtype == "F32") std::memcpy(&out.values[static_cast<size_t>(i)], p, 4);
    else if (t.dtype == "F64") {
      double v;
      std::memcpy(&v, p, 8);
      out.values[static_cast<size_t>(i)] = static_cast<float>(v);
    } else if (t.dtype == "F16") {
      uint16_t h;
      std::memcpy(&h, p, 2);
      out.values[static_cast<size_t>(i)] = half_to_float(h);
    } else if (t.dtype == "BF16") {
      uint32_t u = uint32_t(p[0] | (p[1] << 8)) << 16;
      std::memcpy(&out.values[static_cast<size_t>(i)], &u, 4);
    } else if (t.dtype == "I64") {
      std::memcpy(&out.ints[static_cast<size_t>(i)], p, 8);
    } else if (t.dtype == "I32") {
      int32_t v;
      std::memcpy(&v, p, 4);
      out.ints[static_cast<size_t>(i)] = v;
    } else if (t.dtype == "I16") {
      int16_t v;
      std::memcpy(&v, p, 2);
      out.ints[static_cast<size_t>(i)] = v;
    } else if (t.dtype == "I8") {
      out.ints[static_cast<size_t>(i)] = static_cast<int8_t>(p[0]);
    } else {
      out.ints[static_cast<size_t>(i)] = p[0];
    }
    for (size_t k = idx.size(); k-- > 0;) {  // odometer over the shape
      if (++idx[k] < t.size[k]) break;
      idx[k] = 0;
    }
  }
  return out;
}

// The top-level object: a state_dict, or a dict holding one under "state_dict" / "model".
const Obj& state_dict_of(const P& root, const std::string& path) {
  if (root->kind != Obj::kDict) fail("pth", path, ": the pickled object is not a dict (a state_dict is expected)");
  bool any_tensor = false;
  for (size_t k = 1; k < root->items.size(); k += 2) any_tensor |= root->items[k]->kind == Obj::kTensor;
  if (any_tensor) return *root;
  for (const char* key : {"state_dict", "model", "model_state_dict", "net"})
    for (size_t k = 0; k + 1 < root->items.size(); k += 2)
      if (root->items[k]->kind == Obj::kStr && root->items[k]->s == key && root->items[k + 1]->kind == Obj::kDict)
        return *root->items[k + 1];
  fail("pth", path, ": no tensors at the top level nor under 'state_dict' / 'model'");
}

}  // namespace

PthFile parse_pth(const uint8_t* data, size_t size, const std::string& path) {
  PthFile f;
  f.path = path;
  f.git_blob_id = git_blob_id(data, size);
  f.original_superpoint = f.git_blob_id == kSuperPointV1BlobId;
  std::map<std::string, std::vector<uint8_t>> storages;
  P root;
  if (size >= 4 && std::memcmp(data, "PK\x03\x04", 4) == 0) {
    f.format = "zip";
    auto members = parse_zip(data, size, path, "pth");
    std::string pkl;
    for (const auto& [name, bytes] : members)
      if (name.size() >= 8 && name.compare(name.size() - 8, 8, "data.pkl") == 0 && std::count(name.begin(), name.end(), '/') == 1)
        pkl = name;
    if (pkl.empty()) fail("pth", path, ": zip has no <root>/data.pkl member");
    const std::string rootdir = pkl.substr(0, pkl.size() - 8);
    const std::vector<uint8_t>& p = members[pkl];
    Unpickler u(p.data(), p.size(), 0, path);
    root = u.load();
    for (auto& [name, bytes] : members)
      if (name.rfind(rootdir + "data/", 0) == 0) storages[name.substr(rootdir.size() + 5)] = std::move(bytes);
  } else if (size >= 2 && data[0] == 0x80) {
    f.format = "legacy";
    Unpickler u(data, size, 0, path);
    const P magic = u.load();  // 0x1950a86a20f9469cfc6c, an 80-bit LONG1 kept as raw bytes
    if (magic->kind != Obj::kInt || magic->s != std::string("\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8\x50\x19", 10))
      fail("pth", path, ": not a PyTorch checkpoint (legacy magic number missing)");
    const P proto = u.load();
    if (proto->kind != Obj::kInt || proto->i != 1001) fail("pth", path, ": legacy protocol version is not 1001");
    u.load();  // sys_info: endianness and type sizes (little-endian, as every writer we accept)
    root = u.load();
    const P keys = u.load();
    if (keys->kind != Obj::kList) fail("pth", path, ": legacy storage key list missing");
    size_t pos = u.pos();
    // Storage element sizes come from the tensors that reference them.
    std::map<std::string, size_t> esize;
    std::function<void(const P&)> walk = [&](const P& o) {
      if (o->kind == Obj::kTensor) esize[o->s] = dtype_size(o->dtype);
      for (const P& c : o->items) walk(c);
    };
    walk(root);
    for (const P& k : keys->items) {
      if (k->kind != Obj::kStr) fail("pth", path, ": legacy storage key is not a string");
      if (pos + 8 > size) fail("pth", path, ": truncated storage header for '", k->s, "' at offset ", pos);
      int64_t numel;
      std::memcpy(&numel, data + pos, 8);
      pos += 8;
      const size_t es = esize.count(k->s) ? esize[k->s] : 4;
      if (numel < 0 || static_cast<uint64_t>(numel) > (size - pos) / es)
        fail("pth", path, ": storage '", k->s, "' claims ", numel, " elements, beyond the end of the file");
      storages[k->s].assign(data + pos, data + pos + static_cast<size_t>(numel) * es);
      pos += static_cast<size_t>(numel) * es;
    }
  } else {
    fail("pth", path, ": neither a zip (torch >= 1.6) nor a legacy pickle checkpoint (tar checkpoints of torch < 0.4 are not supported)");
  }
  const Obj& sd = state_dict_of(root, path);
  for (size_t k = 0; k + 1 < sd.items.size(); k += 2) {
    const P& key = sd.items[k];
    const P& val = sd.items[k + 1];
    if (key->kind != Obj::kStr) fail("pth", path, ": state_dict key ", k / 2, " is not a string");
    if (val->kind != Obj::kTensor) continue;  // e.g. nested metadata
    auto it = storages.find(val->s);
    if (it == storages.end()) fail("pth", path, ": tensor '", key->s, "' refers to missing storage '", val->s, "'");
    f.tensors.push_back(materialise(key->s, *val, it->second, path));
  }
  return f;
}

PthFile load_pth(const std::string& path) {
  const auto b = read_file(path);
  return parse_pth(reinterpret_cast<const uint8_t*>(b.data()), b.size(), path);
}

}  // namespace evn
