# Shared compile settings and the two helpers every module uses.
add_library(evn_options INTERFACE)
target_compile_options(evn_options INTERFACE -Wall -Wextra -Wno-unused-parameter -Wno-uninitialized -Wno-maybe-uninitialized -Wno-restrict
  $<$<BOOL:${EVN_WERROR}>:-Werror>)
if(EVN_NATIVE)
  target_compile_options(evn_options INTERFACE -march=native)
else()
  target_compile_options(evn_options INTERFACE -march=x86-64-v2)
endif()
if(EVN_BUILD_FUZZ)
  target_compile_options(evn_options INTERFACE -fsanitize=fuzzer-no-link)  # coverage for libFuzzer
endif()
if(EVN_SANITIZE)
  target_compile_options(evn_options INTERFACE -fsanitize=${EVN_SANITIZE} -fno-omit-frame-pointer)
  target_link_options(evn_options INTERFACE -fsanitize=${EVN_SANITIZE})
endif()

# evn_add_library(NAME SRCS a.cc b.cc DEPS evn_core ...) -> target evn_NAME, includes from the repo root.
function(evn_add_library name)
  cmake_parse_arguments(ARG "" "" "SRCS;DEPS" ${ARGN})
  add_library(evn_${name} STATIC ${ARG_SRCS})
  target_include_directories(evn_${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(evn_${name} PUBLIC evn_options ${ARG_DEPS})
endfunction()

# evn_add_test(NAME SRCS ... DEPS ...) -> one gtest binary registered with ctest.
function(evn_add_test name)
  cmake_parse_arguments(ARG "" "" "SRCS;DEPS" ${ARGN})
  add_executable(${name} ${ARG_SRCS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} GTest::gtest GTest::gtest_main)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
    PROPERTIES ENVIRONMENT "EVN_SHARED_DIR=${PROJECT_SOURCE_DIR}/../shared")
endfunction()
