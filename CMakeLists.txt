cmake_minimum_required(VERSION 3.0.2)
project(usv_docking)

find_package(catkin REQUIRED COMPONENTS
  message_generation
  dynamic_reconfigure
  std_msgs
  geometry_msgs
  actionlib_msgs
)

# Installs src/usv_docking through setup.py (package_dir={'': 'src'}).
catkin_python_setup()

add_message_files(
  FILES
  DockPoseEstimate.msg
  ThrustCommand.msg
  DockingState.msg
  ContactEvent.msg
)

add_service_files(
  FILES
  SetMode.srv
)

# pbvs_node's action servers (~dock, ~undock).
add_action_files(
  FILES
  Dock.action
  Undock.action
)

# Live tuning of the controller (rqt_reconfigure); the .cfg reads the
# parameter table from the library.
generate_dynamic_reconfigure_options(
  cfg/Controller.cfg
)

generate_messages(
  DEPENDENCIES
  std_msgs
  geometry_msgs
  actionlib_msgs
)

catkin_package(
  CATKIN_DEPENDS message_runtime dynamic_reconfigure std_msgs geometry_msgs actionlib_msgs
)

# Every executable in scripts/ (thin nodes and CLIs that call the library).
file(GLOB USV_DOCKING_SCRIPTS RELATIVE ${PROJECT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/scripts/*)
catkin_install_python(
  PROGRAMS ${USV_DOCKING_SCRIPTS}
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION}
)

install(DIRECTORY launch config models msg srv action cfg
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION}
)

if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
  # Integration tests: one add_rostest per .test file.
  file(GLOB USV_DOCKING_ROSTESTS RELATIVE ${PROJECT_SOURCE_DIR} ${PROJECT_SOURCE_DIR}/test/rostest/*.test)
  foreach(t ${USV_DOCKING_ROSTESTS})
    add_rostest(${t})
  endforeach()
  # Library tests are pytest (fixtures, parametrize, hypothesis), which nose
  # cannot run: register them with catkin's own test-target helper so
  # `catkin_make run_tests` / `catkin test` run them and collect the XML.
  execute_process(COMMAND ${PYTHON_EXECUTABLE} -c "import pytest" RESULT_VARIABLE USV_DOCKING_NO_PYTEST OUTPUT_QUIET ERROR_QUIET)
  if(USV_DOCKING_NO_PYTEST EQUAL 0)
    catkin_run_tests_target("pytest" "unit" "pytest-unit.xml"
      COMMAND "${PYTHON_EXECUTABLE} -m pytest ${PROJECT_SOURCE_DIR}/test/unit --junitxml=${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME}/pytest-unit.xml"
      WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  else()
    message(WARNING "usv_docking: pytest not importable by ${PYTHON_EXECUTABLE}; library tests not registered (apt install python3-pytest)")
  endif()
endif()
