find_package(nlohmann_json 3 REQUIRED)
evn_add_library(core
  SRCS tensor.cc parallel.cc cpu_peak.cc gemm.cc gemm_packed.cc gemm_packed_bf16.cc conv3x3_bf16.cc precision.cc gemm_bf16.cc im2col.cc conv2d.cc activation.cc batchnorm.cc relu_batchnorm.cc
       pool.cc softmax.cc depth_to_space.cc normalize.cc bilinear.cc pad.cc file_io.cc
       safetensors.cc progress.cc npy.cc zip.cc pth.cc sha1.cc conv_inference.cc winograd.cc
  DEPS Eigen3::Eigen TBB::tbb nlohmann_json::nlohmann_json Threads::Threads z)
set_source_files_properties(sha1.cc PROPERTIES COMPILE_DEFINITIONS EVN_VERSION="${PROJECT_VERSION}")
