evn_add_test(tools_test SRCS eval_data_test.cc DEPS evn_eval_data)
add_test(NAME cli.simulate_extract_match COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/cli_test.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(cli.simulate_extract_match PROPERTIES TIMEOUT 300)
# Kills `evnexus train` with SIGKILL at random moments and checks the resumed run's bytes.
evn_add_test(train_kill_test SRCS train_kill_test.cc DEPS evn_core)
target_compile_definitions(train_kill_test PRIVATE EVN_CLI="$<TARGET_FILE:evnexus>")
add_dependencies(train_kill_test evnexus)
# `evnexus demo` at a tiny size: stages, table, rerun, --data, bad input.
add_test(NAME cli.demo COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/demo_test.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(cli.demo PROPERTIES TIMEOUT 400)
# Both exported networks run in ONNX Runtime against our inference path (skips without node/ORT).
add_test(NAME cli.onnxruntime_parity COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/onnxruntime_test.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(cli.onnxruntime_parity PROPERTIES TIMEOUT 300)
# `mpirun -n R evnexus simulate`: the same bytes as one process.
if(EVN_HAVE_MPI AND MPIEXEC_EXECUTABLE)
  add_test(NAME dist.simulate_ranks COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/mpi_simulate_test.sh ${PROJECT_BINARY_DIR} ${MPIEXEC_EXECUTABLE})
  set_tests_properties(dist.simulate_ranks PROPERTIES TIMEOUT 300)
endif()
# `mpirun -n 2 evnexus train`: against one process, bit-identical repeat, a killed rank resumed.
if(EVN_HAVE_MPI AND MPIEXEC_EXECUTABLE)
  add_test(NAME dist.train_ranks COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/mpi_train_test.sh ${PROJECT_BINARY_DIR} ${MPIEXEC_EXECUTABLE} ${PROJECT_SOURCE_DIR})
  set_tests_properties(dist.train_ranks PROPERTIES TIMEOUT 400)
endif()
