# headway_proto: the message library (protobuf only, no gRPC), used by core/
# for *.hwlog. The gRPC service library arrives with the server API.
set(HEADWAY_PROTOS
  headway/v1/hwlog.proto
  headway/v1/radio.proto
  headway/v1/sensors.proto
  headway/v1/state.proto
)

set(PROTO_OUT ${CMAKE_CURRENT_BINARY_DIR})
set(PROTO_SRCS)
set(PROTO_HDRS)
foreach(proto ${HEADWAY_PROTOS})
  get_filename_component(dir ${proto} DIRECTORY)
  get_filename_component(name ${proto} NAME_WE)
  set(src ${PROTO_OUT}/${dir}/${name}.pb.cc)
  set(hdr ${PROTO_OUT}/${dir}/${name}.pb.h)
  add_custom_command(
    OUTPUT ${src} ${hdr}
    COMMAND protobuf::protoc
      --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
      --cpp_out=${PROTO_OUT}
      ${CMAKE_CURRENT_SOURCE_DIR}/${proto}
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${proto}
    COMMENT "protoc ${proto}")
  list(APPEND PROTO_SRCS ${src})
  list(APPEND PROTO_HDRS ${hdr})
endforeach()

add_library(headway_proto STATIC ${PROTO_SRCS} ${PROTO_HDRS})
target_include_directories(headway_proto PUBLIC ${PROTO_OUT})
target_link_libraries(headway_proto PUBLIC protobuf::libprotobuf)

# headway_grpc: the Positioning service (messages + gRPC stubs), for the
# server and the clients only; core never links it.
find_program(HEADWAY_GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)
# The gRPC services: headway's own and the standard health protocol (for
# the health probe; the server side is gRPC's built-in).
set(HEADWAY_SERVICES headway/v1/positioning grpc/health/v1/health)
set(svc_out)
foreach(svc ${HEADWAY_SERVICES})
  set(out ${PROTO_OUT}/${svc}.pb.cc ${PROTO_OUT}/${svc}.pb.h
          ${PROTO_OUT}/${svc}.grpc.pb.cc ${PROTO_OUT}/${svc}.grpc.pb.h)
  add_custom_command(
    OUTPUT ${out}
    COMMAND protobuf::protoc
      --proto_path=${CMAKE_CURRENT_SOURCE_DIR}
      --cpp_out=${PROTO_OUT}
      --grpc_out=${PROTO_OUT}
      --plugin=protoc-gen-grpc=${HEADWAY_GRPC_CPP_PLUGIN}
      ${CMAKE_CURRENT_SOURCE_DIR}/${svc}.proto
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${svc}.proto
    COMMENT "protoc + grpc ${svc}.proto")
  list(APPEND svc_out ${out})
endforeach()
add_library(headway_grpc STATIC ${svc_out})
target_include_directories(headway_grpc PUBLIC ${PROTO_OUT})
target_link_libraries(headway_grpc PUBLIC headway_proto gRPC::grpc++)
