<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hexapod_ros</name>
  <version>0.1.0</version>
  <description>ROS 2 tools for a hexapod motion platform: motion planning with safety checks, recording of experiments, offline system identification and diagnosis.</description>
  <maintainer email="hexapod@example.com">hexapod_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every package that hexapod_ros/ (exec_depend) and test/ (test_depend) import, by its rosdep key
       (ROS packages by name; rosdistro's rosdep/python.yaml for the rest). test/test_package_xml.py reads the imports
       with ast and checks this list both ways; requirements.txt pins the same packages for the pip venv.
       A pip package without a rosdep key is a comment of the form "pip-only exec_depend NAME==VERSION: why",
       an optional hardware SDK "optional exec_depend KEY[==VERSION]: why"; the test reads those too. -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- ROS 2 -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>hexapod_msgs</exec_depend>

  <!-- Python libraries with a rosdep key -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- pip keys: rosdep installs these with pip (python-fcl-pip also installs libfcl-dev) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python-fcl-pip</exec_depend>

  <!-- pip-only exec_depend capytaine==3.0.0: no rosdep key in rosdistro (hydrodynamics: hexapod_ros.core.hydro) -->
  <!-- pip-only exec_depend mcap==1.6.0: no rosdep key in rosdistro (bag recovery: hexapod_ros.io.bags.scan) -->
  <!-- optional exec_depend nidaqmx==1.7.0: hardware only (the NI-DAQ backend of the daq node); no rosdep key, and it
       needs NI's driver, which rosdep cannot install; imported lazily, the fake backend needs neither -->
  <!-- optional exec_depend python3-pypylon-pip: hardware only (a Basler camera for camera_tracker); not pinned in
       requirements.txt, install it with the pylon SDK it matches; imported lazily -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>mcap-ros2-support</test_depend>
  <test_depend>python3-catkin-pkg</test_depend>
  <test_depend>lifecycle_msgs</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
