// NumPy .npy and .npz event files: readers and the .npy writer.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "core/error.h"
#include "core/file_io.h"
#include "events/format_base.h"
#include "events/formats.h"
#include "events/readers.h"
#include "core/npy.h"
#include "core/zip.h"
#include <set>
#include <zlib.h>

namespace evn::events {
namespace {
using namespace detail;

class NpyReader : public MemoryReader {
 public:
  explicit NpyReader(const std::string& path) : NpyReader(path, npy_load(path)) {}
  NpyReader(const std::string& path, const NpyArray& a) {
    info_.path = path;
    info_.format = "npy";
    const int64_t n = a.shape.empty() ? 0 : a.shape[0];
    auto want = [&](std::initializer_list<const char*> names) -> const NpyField* {
      for (const char* nm : names)
        if (const NpyField* f = a.field(nm)) return f;
      fail("events", path, ": structured array lacks a field named ", *names.begin(), " (fields: ", field_list(a), ")");
    };
    ev_.reserve(static_cast<size_t>(n));
    if (!a.fields.empty()) {
      const NpyField *ft = want({"t", "ts", "timestamp"}), *fx = want({"x"}), *fy = want({"y"}),
                     *fp = want({"p", "pol", "polarity"});
      const bool seconds = ft->type[1] == 'f';
      if (!seconds && integer_columns(a, n, ft, fx, fy, fp)) return;
      for (int64_t i = 0; i < n; ++i)
        push_checked(seconds ? static_cast<int64_t>(std::llround(a.get_double(i, ft) * 1e6)) : a.get_int(i, ft),
                     a.get_double(i, fx), a.get_double(i, fy), polarity(a.get_int(i, fp), path, i), i);
    } else {
      if (a.shape.size() != 2 || a.shape[1] != 4)
        fail("events", path, ": plain array has shape ", shape_text(a.shape), ", expected [N,4] = (t, x, y, p)");
      const bool seconds = a.descr[1] == 'f';
      for (int64_t i = 0; i < n; ++i)
        push_checked(seconds ? static_cast<int64_t>(std::llround(a.get_double(4 * i) * 1e6)) : a.get_int(4 * i),
                     a.get_double(4 * i + 1), a.get_double(4 * i + 2), polarity(a.get_int(4 * i + 3), path, i), i);
    }
  }

 private:
  static std::string field_list(const NpyArray& a) {
    std::string s;
    for (const auto& f : a.fields) s += (s.empty() ? "" : ", ") + f.name;
    return s;
  }
  static std::string shape_text(const std::vector<int64_t>& s) {
    std::string r = "[";
    for (size_t i = 0; i < s.size(); ++i) r += (i ? "," : "") + std::to_string(s[i]);
    return r + "]";
  }
  // Little-endian integer fields (our writer's layout and most others): column loops instead of a
  // per-element type dispatch, ~20x faster. Returns false for other types (the general path).
  template <class T>
  static bool column(const NpyArray& a, int64_t n, const NpyField* f, T* out, int64_t lo, int64_t hi) {
    bool ok = true;
    const auto load = [&](auto tag) {
      using S = decltype(tag);
      const uint8_t* src = a.data.data() + f->offset;
      for (int64_t i = 0; i < n; ++i) {
        S v;
        std::memcpy(&v, src + static_cast<size_t>(i) * a.item_size, sizeof(S));
        if constexpr (std::is_signed_v<S>) ok &= (static_cast<int64_t>(v) >= lo) & (static_cast<int64_t>(v) <= hi);
        else ok &= static_cast<uint64_t>(v) <= static_cast<uint64_t>(hi);
        out[i] = static_cast<T>(v);
      }
    };
    const std::string& ty = f->type;
    if (ty == "<i8") load(int64_t{});
    else if (ty == "<u8") load(uint64_t{});
    else if (ty == "<i4") load(int32_t{});
    else if (ty == "<u4") load(uint32_t{});
    else if (ty == "<i2") load(int16_t{});
    else if (ty == "<u2") load(uint16_t{});
    else if (ty == "|i1") load(int8_t{});
    else load(uint8_t{});  // "|u1", "|b1"
    return ok;
  }
  // Little-endian integer fields (our writer's layout and most others) go column by column into
  // the stream's own arrays, range-checked on the way. Returns false for other types or any bad
  // value: the general per-element path then runs (and names the bad event).
  bool integer_columns(const NpyArray& a, int64_t n, const NpyField* ft, const NpyField* fx, const NpyField* fy,
                       const NpyField* fp) {
    static const std::set<std::string> kInts = {"<i8", "<u8", "<i4", "<u4", "<i2", "<u2", "|i1", "|u1", "|b1"};
    for (const NpyField* f : {ft, fx, fy, fp})
      if (!kInts.count(f->type)) return false;
    const size_t m = static_cast<size_t>(n);
    ev_.t.resize(m);
    ev_.x.resize(m);
    ev_.y.resize(m);
    ev_.p.resize(m);
    bool ok = column(a, n, ft, ev_.t.data(), INT64_MIN, INT64_MAX);
    ok &= column(a, n, fx, ev_.x.data(), 0, 65535);
    ok &= column(a, n, fy, ev_.y.data(), 0, 65535);
    ok &= column(a, n, fp, ev_.p.data(), -1, 1);
    int8_t* P = ev_.p.data();
    const int64_t* T = ev_.t.data();
    for (size_t k = 0; k < m; ++k) {
      ok &= k == 0 || T[k] >= T[k - 1];
      P[k] = P[k] == 1 ? 1 : -1;
    }
    if (!ok) ev_ = EventStream();
    return ok;
  }
  void push_checked(int64_t t, double x, double y, int8_t p, int64_t i) {
    if (!(x >= 0 && x <= 65535 && y >= 0 && y <= 65535) || x != std::floor(x) || y != std::floor(y))
      fail("events", info_.path, ": event ", i, " has coordinates (", x, ", ", y, "), expected integer pixels");
    if (!ev_.empty() && t < ev_.t.back())
      fail("events", info_.path, ": time goes backwards at event ", i, ": ", t, " us after ", ev_.t.back(), " us");
    ev_.push(static_cast<uint16_t>(x), static_cast<uint16_t>(y), t, p);
  }
};

// .npz: a zip of .npy members, stored or deflated. Either one events array (structured or
// [N,4], as for .npy) or separate t, x, y, p members (np.savez(f, t=..., x=..., y=..., p=...)).
class NpzReader : public MemoryReader {
 public:
  explicit NpzReader(const std::string& path) {
    info_.path = path;
    info_.format = "npz";
    auto members = read_zip(path, "npz");
    auto arr = [&](const std::string& k) { return npy_parse(members[k].data(), members[k].size(), path + ":" + k); };
    if (members.count("t.npy") && members.count("x.npy") && members.count("y.npy") && members.count("p.npy")) {
      const NpyArray t = arr("t.npy"), x = arr("x.npy"), y = arr("y.npy"), p = arr("p.npy");
      const int64_t n = t.count();
      if (x.count() != n || y.count() != n || p.count() != n)
        fail("npz", path, ": members t, x, y, p have ", n, ", ", x.count(), ", ", y.count(), ", ", p.count(), " entries");
      const bool seconds = t.descr[1] == 'f';
      for (int64_t i = 0; i < n; ++i) {
        const int64_t tt = seconds ? static_cast<int64_t>(std::llround(t.get_double(i) * 1e6)) : t.get_int(i);
        const int64_t xx = x.get_int(i), yy = y.get_int(i);
        if (xx < 0 || yy < 0 || xx > 65535 || yy > 65535) fail("npz", path, ": event ", i, " at (", xx, ", ", yy, ")");
        if (!ev_.empty() && tt < ev_.t.back()) fail("npz", path, ": time goes backwards at event ", i);
        ev_.push(static_cast<uint16_t>(xx), static_cast<uint16_t>(yy), tt, polarity(p.get_int(i), path, i));
      }
      return;
    }
    for (auto& [name, bytes] : members) {
      if (name.size() < 4 || name.compare(name.size() - 4, 4, ".npy") != 0) continue;
      NpyReader r(path + ":" + name, npy_parse(bytes.data(), bytes.size(), path + ":" + name));
      while (r.read(ev_, 1 << 22)) {
      }
      return;
    }
    fail("npz", path, ": no .npy member with events (expected one events array or t, x, y, p members)");
  }
};

}  // namespace

std::unique_ptr<EventReader> open_npy(const std::string& path) { return std::make_unique<NpyReader>(path); }
std::unique_ptr<EventReader> open_npz(const std::string& path) { return std::make_unique<NpzReader>(path); }

void write_npy_events(const std::string& path, const EventStream& ev) {
  ev.check(path);
  NpyArray a;
  a.shape = {static_cast<int64_t>(ev.size())};
  a.fields = {{"t", "<i8", 0, 8}, {"x", "<u2", 8, 2}, {"y", "<u2", 10, 2}, {"p", "|i1", 12, 1}};
  a.item_size = 13;
  a.data.resize(ev.size() * 13);
  for (size_t i = 0; i < ev.size(); ++i) {
    uint8_t* d = a.data.data() + 13 * i;
    std::memcpy(d, &ev.t[i], 8);
    std::memcpy(d + 8, &ev.x[i], 2);
    std::memcpy(d + 10, &ev.y[i], 2);
    std::memcpy(d + 12, &ev.p[i], 1);
  }
  npy_save(path, a);
}

}  // namespace evn::events
