evn_add_test(train_test SRCS train_test.cc simulate_test.cc photos_test.cc trainer_test.cc teacher_test.cc pretrain_losses_test.cc pretrain_test.cc
  distill_test.cc DEPS evn_train opencv_imgcodecs)
