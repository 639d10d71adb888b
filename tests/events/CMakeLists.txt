evn_add_test(events_test SRCS events_test.cc hdf5_test.cc aedat4_test.cc esim_test.cc DEPS evn_events ${EVN_HDF5_C_LIBRARIES})
