# empc: the handwritten C runtime, a generated controller and their C unit tests.
#
# Host:        cmake -S . -B build && cmake --build build && ctest --test-dir build
# Cortex-M4F:  cmake -S . -B build-m4 -DCMAKE_TOOLCHAIN_FILE=cmake/arm-none-eabi-cortex-m4f.cmake
#              cmake --build build-m4
# Everywhere: C99 with -Wall -Wextra -Wpedantic -Werror.
cmake_minimum_required(VERSION 3.16)
project(empc C)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# -O3: the controller step is what the 4 kHz budget is about; against -O2 it costs about 3 %
# fewer Cortex-M4 cycles for about 0.4 kB more linked flash (docs/benchmarks/bench.md). empc bench
# builds with the same level.
set(CMAKE_C_FLAGS_RELEASE "-O3")
add_compile_options(-Wall -Wextra -Wpedantic -Werror)

# Generated controller folder (the output of `empc build`); override with
# -DEMPC_CONTROLLER_DIR=/path/to/out.
set(EMPC_CONTROLLER_DIR "${CMAKE_CURRENT_SOURCE_DIR}/generated/nutrunner" CACHE PATH
    "folder written by empc build")

# --- the runtime, compiled and tested on its own --------------------------------------------
file(GLOB EMPC_RUNTIME_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/empc/c_runtime/*.c")
add_library(empc_runtime STATIC ${EMPC_RUNTIME_SOURCES})
target_include_directories(empc_runtime PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/empc/c_runtime")
if(NOT CMAKE_CROSSCOMPILING)
  target_link_libraries(empc_runtime PUBLIC m)
endif()

# --- a generated controller: its own copy of the runtime plus the rendered tables -----------
if(EXISTS "${EMPC_CONTROLLER_DIR}/CMakeSources.txt")
  file(STRINGS "${EMPC_CONTROLLER_DIR}/CMakeSources.txt" EMPC_CONTROLLER_FILES)
  list(TRANSFORM EMPC_CONTROLLER_FILES PREPEND "${EMPC_CONTROLLER_DIR}/")
  add_library(empc_controller STATIC ${EMPC_CONTROLLER_FILES})
  target_include_directories(empc_controller PUBLIC "${EMPC_CONTROLLER_DIR}")
  if(CMAKE_CROSSCOMPILING)
    target_compile_options(empc_controller PRIVATE -fstack-usage)
  endif()
endif()

# --- C unit tests (host only) ---------------------------------------------------------------
if(NOT CMAKE_CROSSCOMPILING)
  enable_testing()
  file(GLOB EMPC_C_TESTS CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/tests/c/test_*.c")
  foreach(src ${EMPC_C_TESTS})
    get_filename_component(name "${src}" NAME_WE)
    add_executable(${name} "${src}")
    target_link_libraries(${name} PRIVATE empc_runtime)
    add_test(NAME ${name} COMMAND ${name})
  endforeach()
endif()
