evn_add_test(nn_test SRCS nn_test.cc DEPS evn_nn)
