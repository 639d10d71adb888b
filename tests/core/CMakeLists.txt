evn_add_test(core_test SRCS kernels_test.cc bf16_test.cc io_test.cc winograd_test.cc winograd4_test.cc winograd_c16_test.cc centred_bf16_test.cc batchnorm_sync_test.cc DEPS evn_core)
# The image codecs against OpenCV's imgcodecs: the reference only tests link.
find_package(OpenCV REQUIRED COMPONENTS core imgcodecs)
evn_add_test(image_io_test SRCS image_io_test.cc DEPS evn_core opencv_core opencv_imgcodecs)
# core/dist: one process, and (with MPI) 2, 3 and 5 ranks under mpirun (oversubscribed on 2 cores; 5
# exercises the tree's fold-in of the ranks past the largest power of two).
add_executable(dist_test dist_test.cc)
target_link_libraries(dist_test PRIVATE evn_dist GTest::gtest)
add_test(NAME dist.single_process COMMAND dist_test)
if(EVN_HAVE_MPI AND MPIEXEC_EXECUTABLE)
  foreach(r 2 3 5)
    add_test(NAME dist.mpirun_${r}_ranks COMMAND ${MPIEXEC_EXECUTABLE} -n ${r} --oversubscribe $<TARGET_FILE:dist_test>)
    set_tests_properties(dist.mpirun_${r}_ranks PROPERTIES TIMEOUT 120
      ENVIRONMENT "OMPI_ALLOW_RUN_AS_ROOT=1;OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1;OMPI_MCA_rmaps_base_oversubscribe=1;OMPI_MCA_mpi_yield_when_idle=1")
  endforeach()
endif()
