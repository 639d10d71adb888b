find_package(nlohmann_json 3 REQUIRED)
# Image files (core/image_io.h): the codec libraries themselves, not OpenCV's imgcodecs (GDAL and
# ~110 more shared libraries to load in every process).
find_package(PNG REQUIRED)
find_package(JPEG REQUIRED)
find_package(TIFF REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(WEBP REQUIRED IMPORTED_TARGET libwebp)
evn_add_library(core
  SRCS tensor.cc parallel.cc cpu_peak.cc gemm.cc gemm_packed.cc gemm_packed_bf16.cc conv3x3_bf16.cc precision.cc gemm_bf16.cc im2col.cc conv2d.cc activation.cc batchnorm.cc relu_batchnorm.cc
       pool.cc softmax.cc depth_to_space.cc normalize.cc bilinear.cc pad.cc file_io.cc
       safetensors.cc progress.cc npy.cc zip.cc pth.cc sha1.cc conv_inference.cc winograd.cc winograd_c16.cc image_io.cc dynlib.cc
  DEPS Eigen3::Eigen TBB::tbb nlohmann_json::nlohmann_json Threads::Threads z ${CMAKE_DL_LIBS} PNG::PNG JPEG::JPEG TIFF::TIFF PkgConfig::WEBP)
set_source_files_properties(sha1.cc PROPERTIES COMPILE_DEFINITIONS EVN_VERSION="${PROJECT_VERSION}")

# Data-parallel communication (core/dist.h): Open MPI when found (Debian libopenmpi-dev), else one
# rank. A target of its own so MPI's headers and flags touch nothing else.
option(EVN_MPI "Use MPI for data-parallel training when it is found" ON)
evn_add_library(dist SRCS dist.cc DEPS evn_core)
if(EVN_MPI)
  find_package(MPI COMPONENTS C QUIET)
endif()
if(EVN_MPI AND MPI_C_FOUND)
  # Headers only at build time; the library is dlopen'ed by a process a launcher started (dist.cc),
  # so the other processes do not load it.
  list(GET MPI_C_LIBRARIES 0 evn_mpi_lib)
  get_filename_component(evn_mpi_lib "${evn_mpi_lib}" REALPATH)
  target_include_directories(evn_dist PRIVATE ${MPI_C_INCLUDE_DIRS})
  target_compile_definitions(evn_dist PRIVATE EVN_HAVE_MPI EVN_MPI_LIBRARY="${evn_mpi_lib}")
  message(STATUS "MPI: ${evn_mpi_lib}, loaded when mpirun starts the process (data-parallel training)")
else()
  message(STATUS "MPI: not used (one process; install libopenmpi-dev for mpirun)")
endif()
set(EVN_HAVE_MPI ${MPI_C_FOUND} PARENT_SCOPE)
