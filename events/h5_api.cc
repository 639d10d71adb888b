#include "events/h5_api.h"

#include <mutex>

#include "core/dynlib.h"

namespace evn::h5 {

namespace {

Api load() {
  static const DynamicLibrary lib(EVN_HDF5_LIBRARY, "needed for .h5 files");
  // Global scope first: the tests that write HDF5 files link the library themselves.
  auto sym = [&](const char* name) { return lib.symbol(name, true); };
  Api a{};
#define EVN_H5_FN(field, name) a.field = reinterpret_cast<decltype(a.field)>(sym(#name))
  EVN_H5_FN(open, H5open);
  EVN_H5_FN(check_version, H5check_version);
  EVN_H5_FN(Aclose, H5Aclose);
  EVN_H5_FN(Acreate2, H5Acreate2);
  EVN_H5_FN(Aexists, H5Aexists);
  EVN_H5_FN(Aopen, H5Aopen);
  EVN_H5_FN(Aread, H5Aread);
  EVN_H5_FN(Awrite, H5Awrite);
  EVN_H5_FN(Dclose, H5Dclose);
  EVN_H5_FN(Dcreate2, H5Dcreate2);
  EVN_H5_FN(Dget_create_plist, H5Dget_create_plist);
  EVN_H5_FN(Dget_space, H5Dget_space);
  EVN_H5_FN(Dget_type, H5Dget_type);
  EVN_H5_FN(Dopen2, H5Dopen2);
  EVN_H5_FN(Dread, H5Dread);
  EVN_H5_FN(Dwrite, H5Dwrite);
  EVN_H5_FN(Eset_auto2, H5Eset_auto2);
  EVN_H5_FN(Fclose, H5Fclose);
  EVN_H5_FN(Fcreate, H5Fcreate);
  EVN_H5_FN(Fflush, H5Fflush);
  EVN_H5_FN(Fopen, H5Fopen);
  EVN_H5_FN(Gclose, H5Gclose);
  EVN_H5_FN(Gcreate2, H5Gcreate2);
  EVN_H5_FN(Ldelete, H5Ldelete);
  EVN_H5_FN(Lexists, H5Lexists);
  EVN_H5_FN(Pclose, H5Pclose);
  EVN_H5_FN(Pcreate, H5Pcreate);
  EVN_H5_FN(Pget_filter2, H5Pget_filter2);
  EVN_H5_FN(Pget_nfilters, H5Pget_nfilters);
  EVN_H5_FN(Pset_chunk, H5Pset_chunk);
  EVN_H5_FN(Pset_deflate, H5Pset_deflate);
  EVN_H5_FN(Pset_filter, H5Pset_filter);
  EVN_H5_FN(Pset_obj_track_times, H5Pset_obj_track_times);
  EVN_H5_FN(Sclose, H5Sclose);
  EVN_H5_FN(Scopy, H5Scopy);
  EVN_H5_FN(Screate, H5Screate);
  EVN_H5_FN(Screate_simple, H5Screate_simple);
  EVN_H5_FN(Sget_simple_extent_dims, H5Sget_simple_extent_dims);
  EVN_H5_FN(Sget_simple_extent_ndims, H5Sget_simple_extent_ndims);
  EVN_H5_FN(Sget_simple_extent_npoints, H5Sget_simple_extent_npoints);
  EVN_H5_FN(Sselect_hyperslab, H5Sselect_hyperslab);
  EVN_H5_FN(Tclose, H5Tclose);
  EVN_H5_FN(Tget_class, H5Tget_class);
  EVN_H5_FN(Zfilter_avail, H5Zfilter_avail);
  EVN_H5_FN(native_double, H5T_NATIVE_DOUBLE_g);
  EVN_H5_FN(native_float, H5T_NATIVE_FLOAT_g);
  EVN_H5_FN(native_int64, H5T_NATIVE_INT64_g);
  EVN_H5_FN(native_uint16, H5T_NATIVE_UINT16_g);
  EVN_H5_FN(native_uint64, H5T_NATIVE_UINT64_g);
  EVN_H5_FN(native_uint8, H5T_NATIVE_UINT8_g);
  EVN_H5_FN(ieee_f32le, H5T_IEEE_F32LE_g);
  EVN_H5_FN(ieee_f64le, H5T_IEEE_F64LE_g);
  EVN_H5_FN(std_i64le, H5T_STD_I64LE_g);
  EVN_H5_FN(std_u16le, H5T_STD_U16LE_g);
  EVN_H5_FN(std_u64le, H5T_STD_U64LE_g);
  EVN_H5_FN(std_u8le, H5T_STD_U8LE_g);
  EVN_H5_FN(dataset_create, H5P_CLS_DATASET_CREATE_ID_g);
  EVN_H5_FN(group_create, H5P_CLS_GROUP_CREATE_ID_g);
#undef EVN_H5_FN
  return a;
}

}  // namespace

const Api& api() {
  static std::once_flag once;
  static Api a;
  std::call_once(once, [] { a = load(); });
  return a;
}

}  // namespace evn::h5
