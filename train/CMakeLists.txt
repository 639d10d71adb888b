evn_add_library(train SRCS optim.cc schedule.cc ema.cc checkpoint.cc synthetic_step.cc DEPS evn_nn)
