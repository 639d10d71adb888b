find_package(OpenCV REQUIRED COMPONENTS core calib3d imgproc)
find_package(Ceres REQUIRED)
find_package(yaml-cpp REQUIRED)
evn_add_library(geometry
  SRCS camera.cc homography.cc matching.cc fundamental.cc pose.cc metrics.cc trajectory.cc scene.cc rectify.cc
  DEPS evn_core opencv_core opencv_calib3d opencv_imgproc Ceres::ceres yaml-cpp)
