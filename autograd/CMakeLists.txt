evn_add_library(autograd SRCS var.cc ops.cc DEPS evn_core)
