# Bare-metal support for the MPS2 boards under QEMU (reset, vectors, semihosting, newlib's
# system calls, the instruction counter): link it into a program built with the toolchain
# file targets/arm-none-eabi.cmake.
add_library(osp_mps2_board STATIC ${CMAKE_CURRENT_LIST_DIR}/board_mps2.c)
target_include_directories(osp_mps2_board PUBLIC ${CMAKE_CURRENT_LIST_DIR})
target_link_options(osp_mps2_board INTERFACE -nostartfiles -T ${CMAKE_CURRENT_LIST_DIR}/mps2.ld
                    --specs=nano.specs -u _printf_float -Wl,--gc-sections) # printf("%f") on the console
