evn_add_test(autograd_test SRCS gradcheck_test.cc profile_test.cc DEPS evn_autograd)
