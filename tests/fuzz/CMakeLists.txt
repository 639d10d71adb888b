# Built only with -DEVN_BUILD_FUZZ=ON and clang (tests/fuzz/run_fuzz.sh does that).
foreach(fmt evt2 evt3 dat aedat4 aedat2 npz npy safetensors pth camchain)
  add_executable(fuzz_${fmt} fuzz_parsers.cc)
  target_compile_definitions(fuzz_${fmt} PRIVATE EVN_FUZZ_FORMAT="${fmt}" EVN_FUZZ_EXT="$<IF:$<STREQUAL:${fmt},evt2>,raw,$<IF:$<STREQUAL:${fmt},evt3>,raw,$<IF:$<STREQUAL:${fmt},camchain>,yaml,${fmt}>>>")
  target_link_libraries(fuzz_${fmt} PRIVATE evn_events)
  target_compile_options(fuzz_${fmt} PRIVATE -fsanitize=fuzzer)
  target_link_options(fuzz_${fmt} PRIVATE -fsanitize=fuzzer)
endforeach()
# The camchain target compiles only the two geometry files it needs (the whole geometry library
# under ASan would double the fuzz build).
find_package(OpenCV REQUIRED COMPONENTS core calib3d)
find_package(yaml-cpp REQUIRED)
target_sources(fuzz_camchain PRIVATE ${PROJECT_SOURCE_DIR}/geometry/rectify.cc ${PROJECT_SOURCE_DIR}/geometry/camera.cc)
target_compile_definitions(fuzz_camchain PRIVATE EVN_FUZZ_CAMCHAIN=1)
target_link_libraries(fuzz_camchain PRIVATE opencv_core opencv_calib3d yaml-cpp)
