# CMake toolchain file for the Cortex-M targets (Debian: gcc-arm-none-eabi, libnewlib-arm-none-eabi):
#
#     cmake -S examples/firmware -B build-m4 -DCMAKE_TOOLCHAIN_FILE=targets/arm-none-eabi.cmake -DOSP_CPU=m4
#
# OSP_CPU: m4 = Cortex-M4F (single-precision FPU, QEMU mps2-an386),
#          m7 = Cortex-M7 (double-precision FPU, QEMU mps2-an500).
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)
set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY) # no startup code for a test program
set(OSP_CPU m4 CACHE STRING "m4 (Cortex-M4F) or m7 (Cortex-M7)")
if(OSP_CPU STREQUAL "m4")
  set(OSP_CPU_FLAGS "-mthumb -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard")
elseif(OSP_CPU STREQUAL "m7")
  set(OSP_CPU_FLAGS "-mthumb -mcpu=cortex-m7 -mfpu=fpv5-d16 -mfloat-abi=hard")
else()
  message(FATAL_ERROR "OSP_CPU must be m4 or m7, not ${OSP_CPU}")
endif()
set(CMAKE_C_FLAGS_INIT "${OSP_CPU_FLAGS} -ffunction-sections -fdata-sections")
set(CMAKE_EXE_LINKER_FLAGS_INIT "${OSP_CPU_FLAGS}")
