find_package(OpenCV REQUIRED COMPONENTS core calib3d)
find_package(Ceres REQUIRED)
evn_add_library(geometry
  SRCS camera.cc homography.cc matching.cc fundamental.cc pose.cc metrics.cc
  DEPS evn_core opencv_core opencv_calib3d Ceres::ceres)
