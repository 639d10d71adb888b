find_package(HDF5 REQUIRED COMPONENTS C)
evn_add_library(events
  SRCS event_stream.cc readers.cc format_base.cc evt2.cc evt3.cc dat.cc npy_events.cc text_events.cc aedat2.cc hdf5_events.cc aedat4.cc voxel_grid.cc pseudo_image.cc warp.cc esim.cc h5_api.cc
  DEPS evn_core lz4 zstd z)
target_include_directories(evn_events PUBLIC ${HDF5_C_INCLUDE_DIRS})
target_compile_definitions(evn_events PUBLIC ${HDF5_C_DEFINITIONS})
# HDF5's headers only: events/h5_api.h dlopens the library on the first HDF5 call.
list(GET HDF5_C_LIBRARIES 0 evn_hdf5_lib)
get_filename_component(evn_hdf5_lib "${evn_hdf5_lib}" REALPATH)
set_source_files_properties(h5_api.cc PROPERTIES COMPILE_DEFINITIONS EVN_HDF5_LIBRARY="${evn_hdf5_lib}")
set(EVN_HDF5_C_LIBRARIES ${HDF5_C_LIBRARIES} PARENT_SCOPE)  # tests that write HDF5 files directly
