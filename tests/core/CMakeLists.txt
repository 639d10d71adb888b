evn_add_test(core_test SRCS kernels_test.cc bf16_test.cc io_test.cc winograd_test.cc DEPS evn_core)
