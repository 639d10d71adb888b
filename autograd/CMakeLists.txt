evn_add_library(autograd SRCS var.cc ops.cc profile.cc DEPS evn_core)
