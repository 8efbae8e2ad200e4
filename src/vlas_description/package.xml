<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vlas_description</name>
  <version>0.1.0</version>
  <description>Robot descriptions (URDF, joint limits) of the UR5 and Franka Panda used by the sim, the detokenizer and the driver stub.</description>
  <maintainer email="vlas-cell@example.com">VLAS cell maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
