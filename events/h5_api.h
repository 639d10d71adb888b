#pragma once
// HDF5, loaded when first used. Linked, libhdf5 and the ~30 libraries it pulls in (curl, TLS,
// Kerberos, szip) cost every evnexus process ~15 ms of dynamic loading, though only the HDF5
// readers and writers need them. Include this instead of <hdf5.h>: the HDF5 calls and the
// predefined type and class ids used in this project resolve through a table that dlopen fills on
// the first call (a clear error names the library if it cannot be loaded). New calls: add them to
// the table here and in h5_api.cc.
#include <hdf5.h>

namespace evn::h5 {

struct Api {
  decltype(&::H5open) open;
  decltype(&::H5check_version) check_version;
  decltype(&::H5Aclose) Aclose;
  decltype(&::H5Acreate2) Acreate2;
  decltype(&::H5Aexists) Aexists;
  decltype(&::H5Aopen) Aopen;
  decltype(&::H5Aread) Aread;
  decltype(&::H5Awrite) Awrite;
  decltype(&::H5Dclose) Dclose;
  decltype(&::H5Dcreate2) Dcreate2;
  decltype(&::H5Dget_create_plist) Dget_create_plist;
  decltype(&::H5Dget_space) Dget_space;
  decltype(&::H5Dget_type) Dget_type;
  decltype(&::H5Dopen2) Dopen2;
  decltype(&::H5Dread) Dread;
  decltype(&::H5Dwrite) Dwrite;
  decltype(&::H5Eset_auto2) Eset_auto2;
  decltype(&::H5Fclose) Fclose;
  decltype(&::H5Fcreate) Fcreate;
  decltype(&::H5Fflush) Fflush;
  decltype(&::H5Fopen) Fopen;
  decltype(&::H5Gclose) Gclose;
  decltype(&::H5Gcreate2) Gcreate2;
  decltype(&::H5Ldelete) Ldelete;
  decltype(&::H5Lexists) Lexists;
  decltype(&::H5Pclose) Pclose;
  decltype(&::H5Pcreate) Pcreate;
  decltype(&::H5Pget_filter2) Pget_filter2;
  decltype(&::H5Pget_nfilters) Pget_nfilters;
  decltype(&::H5Pset_chunk) Pset_chunk;
  decltype(&::H5Pset_deflate) Pset_deflate;
  decltype(&::H5Pset_filter) Pset_filter;
  decltype(&::H5Pset_obj_track_times) Pset_obj_track_times;
  decltype(&::H5Sclose) Sclose;
  decltype(&::H5Scopy) Scopy;
  decltype(&::H5Screate) Screate;
  decltype(&::H5Screate_simple) Screate_simple;
  decltype(&::H5Sget_simple_extent_dims) Sget_simple_extent_dims;
  decltype(&::H5Sget_simple_extent_ndims) Sget_simple_extent_ndims;
  decltype(&::H5Sget_simple_extent_npoints) Sget_simple_extent_npoints;
  decltype(&::H5Sselect_hyperslab) Sselect_hyperslab;
  decltype(&::H5Tclose) Tclose;
  decltype(&::H5Tget_class) Tget_class;
  decltype(&::H5Zfilter_avail) Zfilter_avail;
  // The library's predefined ids (valid after H5open, which the id macros call first).
  hid_t *native_double, *native_float, *native_int64, *native_uint16, *native_uint64, *native_uint8;
  hid_t *ieee_f32le, *ieee_f64le, *std_i64le, *std_u16le, *std_u64le, *std_u8le;
  hid_t *dataset_create, *group_create;
};

const Api& api();  // loads the library on the first call (thread-safe); throws naming it on failure

}  // namespace evn::h5

#define H5open evn::h5::api().open
#define H5check_version evn::h5::api().check_version
#define H5Aclose evn::h5::api().Aclose
#define H5Acreate2 evn::h5::api().Acreate2
#define H5Aexists evn::h5::api().Aexists
#define H5Aopen evn::h5::api().Aopen
#define H5Aread evn::h5::api().Aread
#define H5Awrite evn::h5::api().Awrite
#define H5Dclose evn::h5::api().Dclose
#define H5Dcreate2 evn::h5::api().Dcreate2
#define H5Dget_create_plist evn::h5::api().Dget_create_plist
#define H5Dget_space evn::h5::api().Dget_space
#define H5Dget_type evn::h5::api().Dget_type
#define H5Dopen2 evn::h5::api().Dopen2
#define H5Dread evn::h5::api().Dread
#define H5Dwrite evn::h5::api().Dwrite
#define H5Eset_auto2 evn::h5::api().Eset_auto2
#define H5Fclose evn::h5::api().Fclose
#define H5Fcreate evn::h5::api().Fcreate
#define H5Fflush evn::h5::api().Fflush
#define H5Fopen evn::h5::api().Fopen
#define H5Gclose evn::h5::api().Gclose
#define H5Gcreate2 evn::h5::api().Gcreate2
#define H5Ldelete evn::h5::api().Ldelete
#define H5Lexists evn::h5::api().Lexists
#define H5Pclose evn::h5::api().Pclose
#define H5Pcreate evn::h5::api().Pcreate
#define H5Pget_filter2 evn::h5::api().Pget_filter2
#define H5Pget_nfilters evn::h5::api().Pget_nfilters
#define H5Pset_chunk evn::h5::api().Pset_chunk
#define H5Pset_deflate evn::h5::api().Pset_deflate
#define H5Pset_filter evn::h5::api().Pset_filter
#define H5Pset_obj_track_times evn::h5::api().Pset_obj_track_times
#define H5Sclose evn::h5::api().Sclose
#define H5Scopy evn::h5::api().Scopy
#define H5Screate evn::h5::api().Screate
#define H5Screate_simple evn::h5::api().Screate_simple
#define H5Sget_simple_extent_dims evn::h5::api().Sget_simple_extent_dims
#define H5Sget_simple_extent_ndims evn::h5::api().Sget_simple_extent_ndims
#define H5Sget_simple_extent_npoints evn::h5::api().Sget_simple_extent_npoints
#define H5Sselect_hyperslab evn::h5::api().Sselect_hyperslab
#define H5Tclose evn::h5::api().Tclose
#define H5Tget_class evn::h5::api().Tget_class
#define H5Zfilter_avail evn::h5::api().Zfilter_avail
// hdf5.h spells these (H5OPEN name_g): the variables become the table's.
#define H5T_NATIVE_DOUBLE_g (*evn::h5::api().native_double)
#define H5T_NATIVE_FLOAT_g (*evn::h5::api().native_float)
#define H5T_NATIVE_INT64_g (*evn::h5::api().native_int64)
#define H5T_NATIVE_UINT16_g (*evn::h5::api().native_uint16)
#define H5T_NATIVE_UINT64_g (*evn::h5::api().native_uint64)
#define H5T_NATIVE_UINT8_g (*evn::h5::api().native_uint8)
#define H5T_IEEE_F32LE_g (*evn::h5::api().ieee_f32le)
#define H5T_IEEE_F64LE_g (*evn::h5::api().ieee_f64le)
#define H5T_STD_I64LE_g (*evn::h5::api().std_i64le)
#define H5T_STD_U16LE_g (*evn::h5::api().std_u16le)
#define H5T_STD_U64LE_g (*evn::h5::api().std_u64le)
#define H5T_STD_U8LE_g (*evn::h5::api().std_u8le)
#define H5P_CLS_DATASET_CREATE_ID_g (*evn::h5::api().dataset_create)
#define H5P_CLS_GROUP_CREATE_ID_g (*evn::h5::api().group_create)
