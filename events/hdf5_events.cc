#include "events/hdf5_events.h"

#include "events/h5_api.h"  // HDF5, loaded on first use
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <numeric>
#include <vector>

#include "core/error.h"
#include "events/formats.h"
#include "events/reader.h"

namespace evn::events {
namespace {

constexpr H5Z_filter_t kBloscFilter = 32001;

// RAII for HDF5 ids.
struct Id {
  hid_t id = -1;
  herr_t (*close)(hid_t) = nullptr;
  Id() = default;
  Id(hid_t i, herr_t (*c)(hid_t)) : id(i), close(c) {}
  Id(const Id&) = delete;
  Id& operator=(const Id&) = delete;
  Id(Id&& o) noexcept : id(o.id), close(o.close) { o.id = -1; }
  Id& operator=(Id&& o) noexcept {
    std::swap(id, o.id);
    std::swap(close, o.close);
    return *this;
  }
  ~Id() {
    if (id >= 0 && close) close(id);
  }
  operator hid_t() const { return id; }
};

void quiet() { H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr); }

bool exists(hid_t file, const std::string& path) {
  // Check each level: H5Lexists fails on missing intermediate groups.
  size_t pos = 0;
  while ((pos = path.find('/', pos + 1)) != std::string::npos)
    if (H5Lexists(file, path.substr(0, pos).c_str(), H5P_DEFAULT) <= 0) return false;
  return H5Lexists(file, path.c_str(), H5P_DEFAULT) > 0;
}

// A 1-D (or [N,4]) dataset read in hyperslabs as int64 / double.
struct Column {
  Id ds, space;
  int64_t n = 0, cols = 1;
  std::string path, file;
  Column(hid_t f, const std::string& file_name, const std::string& p) : path(p), file(file_name) {
    ds = Id(H5Dopen2(f, p.c_str(), H5P_DEFAULT), H5Dclose);
    if (ds < 0) fail("hdf5", file, ": cannot open dataset '", p, "'");
    space = Id(H5Dget_space(ds), H5Sclose);
    const int nd = H5Sget_simple_extent_ndims(space);
    hsize_t dims[2] = {0, 0};
    if (nd < 1 || nd > 2) fail("hdf5", file, ": dataset '", p, "' has ", nd, " dimensions, expected 1 or 2");
    H5Sget_simple_extent_dims(space, dims, nullptr);
    n = static_cast<int64_t>(dims[0]);
    cols = nd == 2 ? static_cast<int64_t>(dims[1]) : 1;
    // A filter we cannot decode gives a clear message instead of HDF5's generic read error.
    Id dcpl(H5Dget_create_plist(ds), H5Pclose);
    const int nf = H5Pget_nfilters(dcpl);
    for (int i = 0; i < nf; ++i) {
      unsigned flags = 0;
      size_t nelm = 0;
      char name[64] = {0};
      unsigned cfg = 0;
      const H5Z_filter_t fid = H5Pget_filter2(dcpl, static_cast<unsigned>(i), &flags, &nelm, nullptr, sizeof(name), name, &cfg);
      if (H5Zfilter_avail(fid) <= 0)
        fail("hdf5", file, ": dataset '", p, "' uses compression filter ", fid, " (", name, ") which is not available",
             fid == kBloscFilter ? "; install Debian's hdf5-filter-plugin-blosc-serial" : "");
    }
  }
  template <class T>
  void read(int64_t start, int64_t count, T* out, hid_t mem_type) const {
    if (count <= 0) return;
    hsize_t off[2] = {static_cast<hsize_t>(start), 0}, cnt[2] = {static_cast<hsize_t>(count), static_cast<hsize_t>(cols)};
    Id fs(H5Scopy(space), H5Sclose);
    H5Sselect_hyperslab(fs, H5S_SELECT_SET, off, nullptr, cnt, nullptr);
    Id ms(H5Screate_simple(cols > 1 ? 2 : 1, cnt, nullptr), H5Sclose);
    if (H5Dread(ds, mem_type, ms, fs, H5P_DEFAULT, out) < 0)
      fail("hdf5", file, ": reading '", path, "' elements [", start, ", ", start + count, ") failed");
  }
  int64_t at_int(int64_t i) const {
    int64_t v = 0;
    read(i, 1, &v, H5T_NATIVE_INT64);
    return v;
  }
};

// A scalar integer dataset as DSEC's EventSlicer reads it (int(h5f[name][()])): a 0-dimensional
// dataset (how h5py writes np.int64(...)) or a one-element array, of any integer or float type.
int64_t read_scalar_int(hid_t f, const std::string& file, const std::string& p) {
  Id ds(H5Dopen2(f, p.c_str(), H5P_DEFAULT), H5Dclose);
  if (ds < 0) fail("hdf5", file, ": cannot open dataset '", p, "'");
  Id space(H5Dget_space(ds), H5Sclose);
  const int nd = H5Sget_simple_extent_ndims(space);
  const hssize_t n = H5Sget_simple_extent_npoints(space);
  if (nd < 0 || n != 1) {
    std::vector<hsize_t> dims(static_cast<size_t>(std::max(nd, 0)));
    if (nd > 0) H5Sget_simple_extent_dims(space, dims.data(), nullptr);
    std::string shape = "[";
    for (size_t i = 0; i < dims.size(); ++i) shape += (i ? "," : "") + std::to_string(dims[i]);
    fail("hdf5", file, ": dataset '", p, "' has shape ", shape, "], expected a scalar or one element");
  }
  Id type(H5Dget_type(ds), H5Tclose);
  const H5T_class_t cls = H5Tget_class(type);
  if (cls == H5T_FLOAT) {
    double v = 0;
    if (H5Dread(ds, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, &v) < 0 || !std::isfinite(v))
      fail("hdf5", file, ": reading '", p, "' failed or gave a non-finite value");
    return static_cast<int64_t>(v);  // int() truncates, as Python's
  }
  if (cls != H5T_INTEGER) fail("hdf5", file, ": dataset '", p, "' is not a number (HDF5 type class ", static_cast<int>(cls), ")");
  int64_t v = 0;
  if (H5Dread(ds, H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, &v) < 0) fail("hdf5", file, ": reading '", p, "' failed");
  return v;
}

// t in us of row i of an [N,4] f64 event dataset (x, y, t s, p): MVSEC and EI-Nexus' rectified file.
int64_t row_time_us(const Column& c, int64_t i) {
  double row[4];
  c.read(i, 1, row, H5T_NATIVE_DOUBLE);
  return static_cast<int64_t>(std::llround(row[2] * 1e6));
}

// First index in [lo, hi) whose time_at is >= t (times non-decreasing); hi when none.
template <class TimeAt>
int64_t first_at_or_after(int64_t lo, int64_t hi, int64_t t, TimeAt time_at) {
  while (lo < hi) {
    const int64_t mid = lo + (hi - lo) / 2;
    if (time_at(mid) < t) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}

class Hdf5Reader : public EventReader {
 public:
  explicit Hdf5Reader(const std::string& path) {
    quiet();
    info_.path = path;
    file_ = Id(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
    if (file_ < 0) fail("hdf5", path, ": cannot open as HDF5");
    if (exists(file_, "/events/x")) {
      for (const char* k : {"/events/y", "/events/t", "/events/p"})
        if (!exists(file_, k)) fail("hdf5", path, ": has /events/x but no dataset '", k, "'");
      x_ = std::make_unique<Column>(file_, path, "/events/x");
      y_ = std::make_unique<Column>(file_, path, "/events/y");
      t_ = std::make_unique<Column>(file_, path, "/events/t");
      p_ = std::make_unique<Column>(file_, path, "/events/p");
      for (const Column* c : {y_.get(), t_.get(), p_.get()})
        if (c->n != x_->n)
          fail("hdf5", path, ": dataset '", c->path, "' has ", c->n, " entries, /events/x has ", x_->n);
      n_ = x_->n;
      if (exists(file_, "/t_offset")) t_offset_ = read_scalar_int(file_, path, "/t_offset");
      if (exists(file_, "/ms_to_idx")) ms_ = std::make_unique<Column>(file_, path, "/ms_to_idx");
      info_.format = t_offset_ != 0 || exists(file_, "/t_offset") ? "dsec-h5" : "tumvie-h5";
      read_geometry_attributes();
    } else if (exists(file_, "/davis/left/events")) {
      mvsec_ = std::make_unique<Column>(file_, path, "/davis/left/events");
      if (mvsec_->cols != 4)
        fail("hdf5", path, ": /davis/left/events has ", mvsec_->cols, " columns, expected 4 (x, y, t, p)");
      n_ = mvsec_->n;
      info_.format = "mvsec-h5";
      info_.width = 346;  // DAVIS 346
      info_.height = 260;
      info_.geometry_source = "format";
    } else {
      fail("hdf5", path, ": no event datasets found (expected /events/{x,y,t,p} or /davis/left/events)");
    }
  }

  bool read(EventStream& out, size_t max_events) override {
    const int64_t cnt = std::min<int64_t>(static_cast<int64_t>(max_events), n_ - next_);
    if (cnt <= 0) return false;
    append(out, next_, cnt);
    next_ += cnt;
    return next_ < n_;
  }

  // First index with t >= t_us (absolute us).
  int64_t seek(int64_t t_us) const {
    if (n_ == 0) return 0;
    int64_t lo = 0, hi = n_;
    if (ms_ && ms_->n > 0) {
      const int64_t rel = t_us - t_offset_;
      const int64_t ms = rel <= 0 ? 0 : rel / 1000;
      if (ms >= ms_->n) lo = ms_->at_int(ms_->n - 1);
      else {
        lo = ms_->at_int(ms);
        hi = ms + 1 < ms_->n ? std::min(n_, ms_->at_int(ms + 1) + 1) : n_;
      }
      lo = std::clamp<int64_t>(lo, 0, n_);
    }
    // Binary search within the millisecond (or the whole file).
    return first_at_or_after(lo, hi, t_us, [&](int64_t i) { return time_at(i); });
  }
  // seek() for every time, in one pass over the timestamps when the file has no ms_to_idx.
  std::vector<int64_t> seek_all(const std::vector<int64_t>& t_us) const {
    std::vector<int64_t> out(t_us.size(), n_);
    if (ms_ && ms_->n > 0) {
      for (size_t q = 0; q < t_us.size(); ++q) out[q] = seek(t_us[q]);
      return out;
    }
    std::vector<size_t> order(t_us.size());
    std::iota(order.begin(), order.end(), size_t{0});
    std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return t_us[a] < t_us[b]; });
    constexpr int64_t kBlock = 1 << 16;  // rows per read: whole chunks of our writers' layouts
    std::vector<double> rows;
    std::vector<int64_t> ts;
    size_t q = 0;
    int64_t prev = INT64_MIN;
    for (int64_t start = 0; start < n_ && q < order.size(); start += kBlock) {
      const int64_t cnt = std::min(kBlock, n_ - start);
      ts.resize(static_cast<size_t>(cnt));
      if (mvsec_) {
        rows.resize(static_cast<size_t>(cnt) * 4);
        mvsec_->read(start, cnt, rows.data(), H5T_NATIVE_DOUBLE);
        for (int64_t k = 0; k < cnt; ++k) ts[static_cast<size_t>(k)] = std::llround(rows[4 * static_cast<size_t>(k) + 2] * 1e6);
      } else {
        t_->read(start, cnt, ts.data(), H5T_NATIVE_INT64);
        for (int64_t& v : ts) v += t_offset_;
      }
      for (int64_t k = 0; k < cnt && q < order.size(); ++k) {
        const int64_t t = ts[static_cast<size_t>(k)];
        if (t < prev)
          fail("hdf5", info_.path, ": time goes backwards at event ", start + k, ": ", t, " us after ", prev, " us");
        prev = t;
        for (; q < order.size() && t_us[order[q]] <= t; ++q) out[order[q]] = start + k;
      }
    }
    return out;
  }
  void set_position(int64_t i) { next_ = std::clamp<int64_t>(i, 0, n_); }
  int64_t size() const { return n_; }

 private:
  int64_t time_at(int64_t i) const {
    return mvsec_ ? row_time_us(*mvsec_, i) : t_->at_int(i) + t_offset_;
  }
  void read_geometry_attributes() {
    int w = 0, h = 0;
    for (auto [name, dst] : {std::pair<const char*, int*>{"width", &w}, {"height", &h}}) {
      if (H5Aexists(file_, name) > 0) {
        Id a(H5Aopen(file_, name, H5P_DEFAULT), H5Aclose);
        int64_t v = 0;
        H5Aread(a, H5T_NATIVE_INT64, &v);
        *dst = static_cast<int>(v);
      }
    }
    if (w > 0 && h > 0) {
      info_.width = w;
      info_.height = h;
      info_.geometry_source = "header";
    }
  }
  void append(EventStream& out, int64_t start, int64_t cnt) {
    const size_t s0 = out.size();
    out.x.resize(s0 + static_cast<size_t>(cnt));
    out.y.resize(s0 + static_cast<size_t>(cnt));
    out.t.resize(s0 + static_cast<size_t>(cnt));
    out.p.resize(s0 + static_cast<size_t>(cnt));
    if (mvsec_) {
      std::vector<double> rows(static_cast<size_t>(cnt) * 4);
      mvsec_->read(start, cnt, rows.data(), H5T_NATIVE_DOUBLE);
      for (int64_t k = 0; k < cnt; ++k) {
        const double* r = rows.data() + 4 * k;
        if (!(r[0] >= 0 && r[1] >= 0 && r[0] < 65536 && r[1] < 65536) || !std::isfinite(r[2]))
          fail("hdf5", info_.path, ": /davis/left/events row ", start + k, " = (", r[0], ", ", r[1], ", ", r[2], ", ", r[3],
               ") is not a valid event");
        out.x[s0 + static_cast<size_t>(k)] = static_cast<uint16_t>(r[0]);
        out.y[s0 + static_cast<size_t>(k)] = static_cast<uint16_t>(r[1]);
        out.t[s0 + static_cast<size_t>(k)] = static_cast<int64_t>(std::llround(r[2] * 1e6));
        out.p[s0 + static_cast<size_t>(k)] = r[3] > 0 ? 1 : -1;
      }
    } else {
      std::vector<uint8_t> pv(static_cast<size_t>(cnt));
      x_->read(start, cnt, out.x.data() + s0, H5T_NATIVE_UINT16);
      y_->read(start, cnt, out.y.data() + s0, H5T_NATIVE_UINT16);
      t_->read(start, cnt, out.t.data() + s0, H5T_NATIVE_INT64);
      p_->read(start, cnt, pv.data(), H5T_NATIVE_UINT8);
      for (int64_t k = 0; k < cnt; ++k) {
        const size_t j = s0 + static_cast<size_t>(k);
        out.t[j] += t_offset_;
        if (pv[static_cast<size_t>(k)] > 1)
          fail("hdf5", info_.path, ": /events/p[", start + k, "] = ", int(pv[static_cast<size_t>(k)]), ", expected 0 or 1");
        out.p[j] = pv[static_cast<size_t>(k)] ? 1 : -1;
      }
    }
    for (size_t j = s0; j < out.size(); ++j) {
      if (j > 0 && out.t[j] < out.t[j - 1])
        fail("hdf5", info_.path, ": time goes backwards at event ", start + static_cast<int64_t>(j - s0), ": ", out.t[j],
             " us after ", out.t[j - 1], " us");
      if (info_.width && (out.x[j] >= info_.width || out.y[j] >= info_.height)) {
        ++stats_.out_of_bounds;
      }
    }
    stats_.words += static_cast<uint64_t>(cnt);
  }

  Id file_;
  std::unique_ptr<Column> x_, y_, t_, p_, ms_, mvsec_;
  int64_t n_ = 0, next_ = 0, t_offset_ = 0;
};

}  // namespace

bool hdf5_blosc_available() {
  quiet();
  return H5Zfilter_avail(kBloscFilter) > 0;
}

std::unique_ptr<EventReader> open_hdf5_events(const std::string& path) { return std::make_unique<Hdf5Reader>(path); }

namespace {
EventStream read_rows(Hdf5Reader& r, int64_t a, int64_t b) {
  r.set_position(a);
  EventStream out;
  out.reserve(static_cast<size_t>(std::max<int64_t>(0, b - a)));
  if (b > a) r.read(out, static_cast<size_t>(b - a));
  out.width = r.info().width;
  out.height = r.info().height;
  return out;
}
}  // namespace

EventStream read_hdf5_window(const std::string& path, int64_t t0, int64_t t1) {
  Hdf5Reader r(path);
  const int64_t a = r.seek(t0), b = t1 == INT64_MAX ? r.size() : r.seek(t1);
  return read_rows(r, a, b);
}

std::vector<int64_t> hdf5_first_events_at_or_after(const std::string& path, const std::vector<int64_t>& t_us) {
  return Hdf5Reader(path).seek_all(t_us);
}

std::vector<std::array<int64_t, 2>> hdf5_window_rows(const std::string& path, const std::vector<int64_t>& t_end,
                                                     int64_t window_us) {
  std::vector<int64_t> q;
  for (const int64_t t : t_end) q.insert(q.end(), {t - window_us, t});
  const std::vector<int64_t> at = hdf5_first_events_at_or_after(path, q);
  std::vector<std::array<int64_t, 2>> out(t_end.size());
  for (size_t k = 0; k < out.size(); ++k) out[k] = {at[2 * k], at[2 * k + 1]};
  return out;
}

EventStream read_hdf5_rows(const std::string& path, int64_t begin, int64_t end) {
  Hdf5Reader r(path);
  if (begin < 0 || begin > end || end > r.size())
    fail("hdf5", path, ": events [", begin, ", ", end, ") requested of ", r.size());
  return read_rows(r, begin, end);
}

namespace {
// Writes an HDF5 file through body(file) into a temporary name, then renames it into place.
template <class Fn>
void write_atomic_h5(const char* op, const std::string& path, Fn&& body) {
  quiet();
  const std::string tmp = path + ".tmp." + std::to_string(::getpid());
  {
    Id f(H5Fcreate(tmp.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose);
    if (f < 0) fail(op, path, ": cannot create ", tmp);
    body(static_cast<hid_t>(f));
    H5Fflush(f, H5F_SCOPE_GLOBAL);
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    std::filesystem::remove(tmp);
    fail(op, path, ": rename failed: ", ec.message());
  }
}
}  // namespace

void write_hdf5_events(const std::string& path, const EventStream& ev, const Hdf5WriteOptions& o) {
  ev.check(path);
  if (o.chunk < 1 || o.gzip_level < 0 || o.gzip_level > 9)
    fail("write_hdf5_events", "invalid options chunk=", o.chunk, " gzip_level=", o.gzip_level);
  if (o.blosc && H5Zfilter_avail(kBloscFilter) <= 0)
    fail("write_hdf5_events", path, ": Blosc filter 32001 not available; install hdf5-filter-plugin-blosc-serial");
  write_atomic_h5("write_hdf5_events", path, [&](hid_t f) {
    Id gcpl(H5Pcreate(H5P_GROUP_CREATE), H5Pclose);
    H5Pset_obj_track_times(gcpl, 0);  // no timestamps in the file: same data, same bytes
    Id g(H5Gcreate2(f, "/events", H5P_DEFAULT, gcpl, H5P_DEFAULT), H5Gclose);
    const hsize_t n = ev.size();
    auto write = [&](const char* name, hid_t file_type, hid_t mem_type, const void* data, hsize_t count) {
      Id sp(H5Screate_simple(1, &count, nullptr), H5Sclose);
      Id dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
      H5Pset_obj_track_times(dcpl, 0);
      if (count > 0) {
        const hsize_t ch = std::min<hsize_t>(static_cast<hsize_t>(o.chunk), count);
        H5Pset_chunk(dcpl, 1, &ch);
        if (o.blosc) {
          // cd_values: reserved x4 (filled by the filter), level 5, shuffle 1, compressor 5 = ZSTD.
          const unsigned cd[7] = {0, 0, 0, 0, 5, 1, 5};
          H5Pset_filter(dcpl, kBloscFilter, H5Z_FLAG_OPTIONAL, 7, cd);
        } else if (o.gzip_level > 0) {
          H5Pset_deflate(dcpl, static_cast<unsigned>(o.gzip_level));
        }
      }
      Id ds(H5Dcreate2(f, name, file_type, sp, H5P_DEFAULT, dcpl, H5P_DEFAULT), H5Dclose);
      if (ds < 0 || (count > 0 && H5Dwrite(ds, mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) < 0))
        fail("write_hdf5_events", path, ": writing dataset ", name, " failed");
    };
    std::vector<uint8_t> p(ev.size());
    for (size_t i = 0; i < ev.size(); ++i) p[i] = ev.p[i] > 0;
    write("/events/x", H5T_STD_U16LE, H5T_NATIVE_UINT16, ev.x.data(), n);
    write("/events/y", H5T_STD_U16LE, H5T_NATIVE_UINT16, ev.y.data(), n);
    write("/events/t", H5T_STD_I64LE, H5T_NATIVE_INT64, ev.t.data(), n);
    write("/events/p", H5T_STD_U8LE, H5T_NATIVE_UINT8, p.data(), n);
    // ms_to_idx[k] = first event with t >= k ms, for k up to the last event's millisecond.
    std::vector<uint64_t> ms;
    if (!ev.empty()) {
      const int64_t last_ms = std::max<int64_t>(0, ev.t.back() / 1000);
      ms.resize(static_cast<size_t>(last_ms) + 2);
      size_t i = 0;
      for (size_t k = 0; k < ms.size(); ++k) {
        while (i < ev.size() && ev.t[i] < static_cast<int64_t>(k) * 1000) ++i;
        ms[k] = i;
      }
    }
    write("/ms_to_idx", H5T_STD_U64LE, H5T_NATIVE_UINT64, ms.data(), ms.size());
    for (auto [name, v] : {std::pair<const char*, int64_t>{"width", ev.width}, {"height", ev.height}}) {
      Id sp(H5Screate(H5S_SCALAR), H5Sclose);
      Id a(H5Acreate2(f, name, H5T_STD_I64LE, sp, H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
      H5Awrite(a, H5T_NATIVE_INT64, &v);
    }
  });
}

namespace {

// One n-D dataset, chunked by leading-dimension slabs and deflated when gzip > 0.
void write_dataset(hid_t f, const std::string& path, const char* name, hid_t file_type, hid_t mem_type, const void* data,
                   std::vector<hsize_t> dims, int gzip) {
  Id sp(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr), H5Sclose);
  Id dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  H5Pset_obj_track_times(dcpl, 0);  // no timestamps in the file: same data, same bytes
  // Parent groups, created explicitly so they carry no timestamps either.
  const std::string full = name;
  for (size_t k = full.find('/', 1); k != std::string::npos; k = full.find('/', k + 1)) {
    const std::string g = full.substr(0, k);
    if (H5Lexists(f, g.c_str(), H5P_DEFAULT) > 0) continue;
    Id gcpl(H5Pcreate(H5P_GROUP_CREATE), H5Pclose);
    H5Pset_obj_track_times(gcpl, 0);
    Id gr(H5Gcreate2(f, g.c_str(), H5P_DEFAULT, gcpl, H5P_DEFAULT), H5Gclose);
    if (gr < 0) fail("write_mvsec_hdf5", path, ": cannot create group ", g);
  }
  hsize_t total = 1;
  for (hsize_t d : dims) total *= d;
  if (total > 0 && gzip > 0) {
    std::vector<hsize_t> ch = dims;
    ch[0] = 1;
    if (dims.size() == 1) ch[0] = std::min<hsize_t>(dims[0], 1 << 16);
    if (dims.size() == 2) ch[0] = std::min<hsize_t>(dims[0], 1 << 14);
    H5Pset_chunk(dcpl, static_cast<int>(ch.size()), ch.data());
    H5Pset_deflate(dcpl, static_cast<unsigned>(gzip));
  }
  Id ds(H5Dcreate2(f, name, file_type, sp, H5P_DEFAULT, dcpl, H5P_DEFAULT), H5Dclose);
  if (ds < 0 || (total > 0 && H5Dwrite(ds, mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) < 0))
    fail("write_mvsec_hdf5", path, ": writing dataset ", name, " failed");
}


}  // namespace

void write_mvsec_hdf5(const std::string& data_path, const std::string& gt_path, const EventStream& ev,
                      const MvsecFrames& fr, int gzip) {
  ev.check(data_path);
  const size_t hw = static_cast<size_t>(fr.width) * fr.height;
  const size_t m = fr.image_ts.size();
  if (fr.width <= 0 || fr.height <= 0 || fr.images.size() != m * hw || (!fr.depth.empty() && fr.depth.size() != m * hw) ||
      fr.poses.size() != fr.pose_ts.size() || gzip < 0 || gzip > 9)
    fail("write_mvsec_hdf5", data_path, ": inconsistent frames: ", fr.images.size(), " image bytes for ", m, " frames of ",
         fr.width, "x", fr.height, ", ", fr.depth.size(), " depth values, ", fr.poses.size(), " poses for ",
         fr.pose_ts.size(), " pose times");
  write_atomic_h5("write_mvsec_hdf5", data_path, [&](hid_t f) {
    std::vector<double> e(ev.size() * 4);
    for (size_t i = 0; i < ev.size(); ++i) {
      e[4 * i] = ev.x[i];
      e[4 * i + 1] = ev.y[i];
      e[4 * i + 2] = static_cast<double>(ev.t[i]) * 1e-6;
      e[4 * i + 3] = ev.p[i];
    }
    write_dataset(f, data_path, "/davis/left/events", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, e.data(), {ev.size(), 4}, gzip);
    write_dataset(f, data_path, "/davis/left/image_raw", H5T_STD_U8LE, H5T_NATIVE_UINT8, fr.images.data(),
                  {m, static_cast<hsize_t>(fr.height), static_cast<hsize_t>(fr.width)}, gzip);
    write_dataset(f, data_path, "/davis/left/image_raw_ts", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, fr.image_ts.data(), {m}, 0);
  });
  write_atomic_h5("write_mvsec_hdf5", gt_path, [&](hid_t f) {
    std::vector<double> P(fr.poses.size() * 16);
    for (size_t k = 0; k < fr.poses.size(); ++k) std::copy(fr.poses[k].begin(), fr.poses[k].end(), P.begin() + 16 * k);
    write_dataset(f, gt_path, "/davis/left/pose", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, P.data(), {fr.poses.size(), 4, 4}, 0);
    write_dataset(f, gt_path, "/davis/left/pose_ts", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, fr.pose_ts.data(),
                  {fr.pose_ts.size()}, 0);
    if (!fr.depth.empty()) {
      write_dataset(f, gt_path, "/davis/left/depth_image_raw", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, fr.depth.data(),
                    {m, static_cast<hsize_t>(fr.height), static_cast<hsize_t>(fr.width)}, gzip);
      write_dataset(f, gt_path, "/davis/left/depth_image_raw_ts", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, fr.image_ts.data(),
                    {m}, 0);
    }
  });
}

void write_mvsec_rectified(const std::string& path, const WarpedEvents& ev, const std::vector<uint8_t>& images,
                           size_t frames, int gzip) {
  const size_t hw = static_cast<size_t>(ev.width) * static_cast<size_t>(ev.height);
  if (ev.width <= 0 || ev.height <= 0 || images.size() != frames * hw || gzip < 0 || gzip > 9)
    fail("write_mvsec_rectified", path, ": ", images.size(), " image bytes for ", frames, " frames of ", ev.width, "x",
         ev.height);
  std::vector<double> e(ev.size() * 4);
  for (size_t i = 0; i < ev.size(); ++i) {
    if (i > 0 && ev.t[i] < ev.t[i - 1]) fail("write_mvsec_rectified", path, ": time goes backwards at event ", i);
    e[4 * i] = ev.x[i];
    e[4 * i + 1] = ev.y[i];
    e[4 * i + 2] = static_cast<double>(ev.t[i]) * 1e-6;
    e[4 * i + 3] = ev.p[i];
  }
  write_atomic_h5("write_mvsec_rectified", path, [&](hid_t f) {
    write_dataset(f, path, "/davis/left/events_rect", H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, e.data(), {ev.size(), 4}, gzip);
    write_dataset(f, path, "/davis/left/image_rect", H5T_STD_U8LE, H5T_NATIVE_UINT8, images.data(),
                  {frames, static_cast<hsize_t>(ev.height), static_cast<hsize_t>(ev.width)}, gzip);
  });
}

WarpedEvents read_mvsec_float_window(const std::string& path, const std::string& dataset, int64_t t0, int64_t t1,
                                     int width, int height) {
  quiet();
  Id f(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  if (f < 0) fail("hdf5", path, ": cannot open as HDF5");
  const std::string ds = dataset.empty() || dataset[0] == '/' ? dataset : "/" + dataset;
  if (!exists(f, ds)) fail("hdf5", path, ": no dataset '", ds, "'");
  const Column c(f, path, ds);
  if (c.cols != 4) fail("hdf5", path, ": ", ds, " has ", c.cols, " columns, expected 4 (x, y, t, p)");
  auto time_at = [&](int64_t i) { return row_time_us(c, i); };
  const int64_t a = first_at_or_after(0, c.n, t0, time_at), b = std::max(a, first_at_or_after(a, c.n, t1, time_at));
  std::vector<double> rows(static_cast<size_t>(b - a) * 4);
  c.read(a, b - a, rows.data(), H5T_NATIVE_DOUBLE);
  WarpedEvents o;
  o.width = width;
  o.height = height;
  o.x.reserve(static_cast<size_t>(b - a));
  o.y.reserve(static_cast<size_t>(b - a));
  o.t.reserve(static_cast<size_t>(b - a));
  o.p.reserve(static_cast<size_t>(b - a));
  for (int64_t k = 0; k < b - a; ++k) {
    const double* r = rows.data() + 4 * k;
    if (!(r[0] >= 0 && r[1] >= 0 && r[0] < width && r[1] < height) || !std::isfinite(r[2]))
      fail("hdf5", path, ": ", ds, " row ", a + k, " = (", r[0], ", ", r[1], ", ", r[2], ", ", r[3], ") is not an event on the ",
           width, "x", height, " sensor");
    const int64_t t = std::llround(r[2] * 1e6);
    if (!o.t.empty() && t < o.t.back())
      fail("hdf5", path, ": ", ds, ": time goes backwards at row ", a + k, ": ", t, " us after ", o.t.back(), " us");
    o.x.push_back(static_cast<float>(r[0]));
    o.y.push_back(static_cast<float>(r[1]));
    o.t.push_back(t);
    o.p.push_back(r[3] > 0 ? 1 : -1);
  }
  return o;
}

std::vector<double> read_hdf5_f64(const std::string& file, const std::string& ds, std::vector<uint64_t>* dims, bool required) {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  const hid_t f = H5Fopen(file.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT);
  if (f < 0) fail("hdf5", file, ": cannot open");
  if (H5Lexists(f, ds.c_str(), H5P_DEFAULT) <= 0) {
    H5Fclose(f);
    if (required) fail("hdf5", file, ": no dataset ", ds);
    return {};
  }
  const hid_t d = H5Dopen2(f, ds.c_str(), H5P_DEFAULT);
  const hid_t sp = H5Dget_space(d);
  const int nd = H5Sget_simple_extent_ndims(sp);
  std::vector<hsize_t> dm(static_cast<size_t>(std::max(nd, 0)));
  H5Sget_simple_extent_dims(sp, dm.data(), nullptr);
  size_t n = 1;
  for (hsize_t x : dm) n *= x;
  std::vector<double> v(n);
  const herr_t r = n ? H5Dread(d, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()) : 0;
  H5Sclose(sp), H5Dclose(d), H5Fclose(f);
  if (r < 0) fail("hdf5", file, ": reading ", ds, " failed");
  if (dims) dims->assign(dm.begin(), dm.end());
  return v;
}

}  // namespace evn::events
