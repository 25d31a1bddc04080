# Debian ships OpenCVConfig.cmake only in the libopencv-dev meta-package, which
# pulls in hundreds of MB. With just the module packages installed
# (libopencv-{core,imgproc,imgcodecs,ml}-dev) we locate the libraries
# ourselves and define opencv_<module> imported targets.
find_path(HEADWAY_OPENCV_INCLUDE_DIR opencv2/core.hpp PATH_SUFFIXES opencv4 REQUIRED)
foreach(module ${HeadwayOpenCV_FIND_COMPONENTS})
  if(NOT TARGET opencv_${module})
    find_library(HEADWAY_OPENCV_${module}_LIBRARY opencv_${module} REQUIRED)
    add_library(opencv_${module} UNKNOWN IMPORTED)
    set_target_properties(opencv_${module} PROPERTIES
      IMPORTED_LOCATION ${HEADWAY_OPENCV_${module}_LIBRARY}
      INTERFACE_INCLUDE_DIRECTORIES ${HEADWAY_OPENCV_INCLUDE_DIR})
  endif()
endforeach()
message(STATUS "OpenCV modules: ${HeadwayOpenCV_FIND_COMPONENTS} (${HEADWAY_OPENCV_INCLUDE_DIR})")
