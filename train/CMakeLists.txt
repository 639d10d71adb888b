find_package(OpenCV REQUIRED COMPONENTS core imgproc features2d calib3d)
evn_add_library(train SRCS optim.cc schedule.cc ema.cc checkpoint.cc synthetic_step.cc convergence.cc simulate.cc photos.cc
  synthetic_shapes.cc config.cc trainer.cc magicpoint.cc homographic_adaptation.cc
  homography_eval.cc superpoint_stage.cc pretrain_losses.cc pose_tasks.cc aligned_pairs.cc pretrain_stage.cc
  target_data.cc distill.cc data_parallel.cc
  DEPS evn_nn evn_events evn_geometry evn_dist opencv_core opencv_imgproc opencv_features2d opencv_calib3d)
# The optimizer loops vectorise only without errno from sqrt (nothing here reads errno).
set_source_files_properties(optim.cc PROPERTIES COMPILE_OPTIONS -fno-math-errno)
