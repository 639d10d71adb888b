find_package(benchmark REQUIRED)
add_executable(bench_engine bench_engine.cc)
target_link_libraries(bench_engine PRIVATE evn_train benchmark::benchmark)
