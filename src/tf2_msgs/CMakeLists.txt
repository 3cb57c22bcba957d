# tf2_msgs' messages, built from their definitions where no ROS 2 install
# provides the package (it is not on PyPI).  Field definitions are those of
# ros2/geometry2 tf2_msgs (Jazzy), so the RIHS01 type hashes are the real
# package's and a full install's tools (RViz, Foxglove, tf2_ros) interoperate
# (tests/integration/test_tf2_msgs.py records the hash).  Only the messages: the
# LookupTransform action and FrameGraph service are not needed here.
# scripts/setup.sh skips this package where tf2_msgs is already importable.
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

# The PyPI wheels' exported Python-generator targets name the include
# directory of the manylinux interpreter they were built with
# (/opt/python/...); CMake refuses an imported target with a missing include
# path, so keep only the directories that exist on this machine.
foreach(dep geometry_msgs std_msgs builtin_interfaces)
  set(target ${dep}::${dep}__rosidl_generator_py)
  if(TARGET ${target})
    get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    set(kept "")
    foreach(dir IN LISTS dirs)
      if(EXISTS "${dir}" OR dir MATCHES "^\\$<")
        list(APPEND kept "${dir}")
      endif()
    endforeach()
    set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${kept}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
