find_package(HDF5 REQUIRED COMPONENTS C)
evn_add_library(events
  SRCS event_stream.cc readers.cc format_base.cc evt2.cc evt3.cc dat.cc npy_events.cc text_events.cc aedat2.cc hdf5_events.cc aedat4.cc voxel_grid.cc pseudo_image.cc warp.cc esim.cc
  DEPS evn_core ${HDF5_C_LIBRARIES} lz4 zstd z)
target_include_directories(evn_events PUBLIC ${HDF5_C_INCLUDE_DIRS})
target_compile_definitions(evn_events PUBLIC ${HDF5_C_DEFINITIONS})
