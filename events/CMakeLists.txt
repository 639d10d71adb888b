evn_add_library(events
  SRCS event_stream.cc readers.cc voxel_grid.cc pseudo_image.cc warp.cc
  DEPS evn_core)
