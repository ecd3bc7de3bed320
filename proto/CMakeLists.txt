# The wire format. Generated code is private to the codec library.
add_library(knotcast_proto STATIC knotcast.proto)
protobuf_generate(TARGET knotcast_proto LANGUAGE cpp)
target_include_directories(knotcast_proto PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}>)
target_link_libraries(knotcast_proto PUBLIC protobuf::libprotobuf)
install(TARGETS knotcast_proto EXPORT knotcastTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
