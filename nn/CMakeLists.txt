evn_add_library(nn SRCS module.cc layers.cc event_branch.cc superpoint.cc keypoints.cc inference.cc DEPS evn_autograd)
