# The firmware example built the embedded way: the core as a subdirectory.
#
#   host:     cmake -S examples/firmware -B build && cmake --build build && build/attitude
#   M4F/M7:   cmake -S examples/firmware -B build-m4 -DCMAKE_TOOLCHAIN_FILE=targets/arm-none-eabi.cmake -DOSP_CPU=m4
#             cmake --build build-m4 && python targets/run.py --elf m4 build-m4/attitude
#             (or qemu-system-arm -machine mps2-an386 ... -kernel build-m4/attitude, see docs/c-core.md)
cmake_minimum_required(VERSION 3.13)
project(osp_firmware_example C)

add_subdirectory(${CMAKE_CURRENT_LIST_DIR}/../../csrc optosphere)
add_executable(attitude attitude.c)
set_target_properties(attitude PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
target_link_libraries(attitude PRIVATE optosphere)
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(attitude PRIVATE -Wall -Wextra -pedantic)
endif()
if(NOT CMAKE_SYSTEM_NAME STREQUAL "Generic")
  # Link frames from the sensors' totals (docs/link.md); on a PC with its simulated HAL (on a
  # board, build it with -DOSP_HAL_PMW3360 and the board functions it declares).
  add_executable(link_stream link_stream.c)
  set_target_properties(link_stream PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
  target_link_libraries(link_stream PRIVATE optosphere_link)
  if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(link_stream PRIVATE -Wall -Wextra -pedantic -Wconversion)
  endif()
endif()
if(CMAKE_SYSTEM_NAME STREQUAL "Generic")
  # A bare-metal build: the MPS2 board support (QEMU) provides startup and the console.
  add_subdirectory(${CMAKE_CURRENT_LIST_DIR}/../../targets/mps2 mps2)
  target_link_libraries(attitude PRIVATE osp_mps2_board)
endif()
