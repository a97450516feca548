# Toolchain file: cross-compile for a Cortex-M4F with the GNU Arm Embedded toolchain.
#   cmake -S . -B build-m4 -DCMAKE_TOOLCHAIN_FILE=cmake/arm-none-eabi-cortex-m4f.cmake
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR cortex-m4)
set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_AR arm-none-eabi-ar)
set(CMAKE_RANLIB arm-none-eabi-ranlib)
set(CMAKE_SIZE arm-none-eabi-size)
# No host executables can run: test-compile a static library, not a program.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)
set(EMPC_CPU_FLAGS "-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard")
# -fno-tree-loop-distribute-patterns keeps the runtime's short copy/zeroing loops inline
# instead of calls into newlib-nano's byte-wise memmove/memset (see docs/benchmarks/bench.md)
set(CMAKE_C_FLAGS_INIT "${EMPC_CPU_FLAGS} -ffunction-sections -fdata-sections -fno-tree-loop-distribute-patterns")
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
