evn_add_test(nn_test SRCS nn_test.cc superpoint_test.cc keypoints_test.cc inference_test.cc DEPS evn_nn)
target_compile_definitions(nn_test PRIVATE EVN_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
