evn_add_test(geometry_test SRCS geometry_test.cc pose_test.cc sim_geometry_test.cc rectify_test.cc DEPS evn_geometry)
