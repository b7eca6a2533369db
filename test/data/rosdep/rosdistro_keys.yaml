# rosdep keys that atr_ros's package.xml uses, as ros/rosdistro defines them, recorded (the entries
# as they are, re-serialised) from https://github.com/ros/rosdistro at commit
# 8468e88ccd523427f9131e39d2af0938f1c298b2 (2026-08-22): rosdep/python.yaml for system and pip packages,
# jazzy/distribution.yaml for ROS packages (a released ROS package's name is its rosdep key).
# test/test_rosdep_keys.py checks package.xml against them. To refresh: copy the same entries
# from a newer commit of ros/rosdistro and update the commit.
rosdistro:
  repository: https://github.com/ros/rosdistro
  commit: 8468e88ccd523427f9131e39d2af0938f1c298b2
rosdep/python.yaml:
  python3-numba:
    debian:
    - python3-numba
    ubuntu:
    - python3-numba
  python3-numpy:
    alpine:
    - py3-numpy
    arch:
    - python-numpy
    debian:
    - python3-numpy
    fedora:
    - python3-numpy
    freebsd:
    - math/py-numpy
    gentoo:
    - dev-python/numpy
    nixos:
    - python3Packages.numpy
    openembedded:
    - python3-numpy@openembedded-core
    opensuse:
    - python3-numpy
    rhel:
    - python%{python3_pkgversion}-numpy
    ubuntu:
    - python3-numpy
  python3-scipy:
    arch:
    - python-scipy
    debian:
    - python3-scipy
    fedora:
    - python3-scipy
    freebsd:
    - py37-scipy
    gentoo:
    - sci-libs/scipy
    macports:
    - py37-scipy
    nixos:
    - python3Packages.scipy
    openembedded:
    - python3-scipy@meta-scipy
    opensuse:
    - python3-scipy
    osx:
      pip:
        depends:
        - gfortran
        packages:
        - scipy
    rhel:
    - python%{python3_pkgversion}-scipy
    ubuntu:
    - python3-scipy
  python3-opencv:
    debian:
    - python3-opencv
    fedora:
    - python3-opencv
    gentoo:
    - media-libs/opencv[python]
    nixos:
    - python3Packages.opencv4
    openembedded:
    - opencv@meta-oe
    opensuse:
    - python3-opencv
    rhel:
      '*':
      - python3-opencv
      '7': null
      '8': null
    ubuntu:
    - python3-opencv
  python3-yaml:
    alpine:
    - py3-yaml
    arch:
    - python-yaml
    debian:
    - python3-yaml
    fedora:
    - python3-PyYAML
    freebsd:
    - devel/py-pyyaml
    gentoo:
    - dev-python/pyyaml
    nixos:
    - python3Packages.pyyaml
    openembedded:
    - python3-pyyaml@openembedded-core
    opensuse:
    - python3-PyYAML
    osx:
      pip:
        packages:
        - pyyaml
    rhel:
    - python%{python3_pkgversion}-yaml
    ubuntu:
    - python3-yaml
  python3-matplotlib:
    alpine:
    - py3-matplotlib
    arch:
    - python-matplotlib
    debian:
    - python3-matplotlib
    fedora:
    - python3-matplotlib
    freebsd:
    - math/py-matplotlib
    gentoo:
    - dev-python/matplotlib
    nixos:
    - python3Packages.matplotlib
    openembedded:
    - python3-matplotlib@meta-python
    opensuse:
    - python3-matplotlib
    osx:
      pip:
        depends:
        - pkg-config
        - freetype
        - libpng12-dev
        packages:
        - matplotlib
    rhel:
      '*':
      - python%{python3_pkgversion}-matplotlib
      '7': null
    slackware:
    - python3-matplotlib
    ubuntu:
    - python3-matplotlib
  python3-trimesh-pip:
    debian:
      pip:
        packages:
        - trimesh
    fedora:
      pip:
        packages:
        - trimesh
    ubuntu:
      pip:
        packages:
        - trimesh
  python3-skimage:
    debian:
    - python3-skimage
    fedora:
    - python3-scikit-image
    gentoo:
    - sci-libs/scikits_image
    nixos:
    - python3Packages.scikitimage
    osx:
      pip:
        packages:
        - scikit-image
    ubuntu:
    - python3-skimage
  python3-sklearn:
    debian:
    - python3-sklearn
    fedora:
    - python3-scikit-learn
    gentoo:
    - sci-libs/scikits_learn
    nixos:
    - python3Packages.scikitlearn
    osx:
      pip:
        packages:
        - scikit-learn
    ubuntu:
    - python3-sklearn
  mcap-ros2-support:
    debian:
      pip:
        packages:
        - mcap-ros2-support
    fedora:
      pip:
        packages:
        - mcap-ros2-support
    gentoo:
      pip:
        packages:
        - mcap-ros2-support
    nixos:
      pip:
        packages:
        - mcap-ros2-support
    osx:
      pip:
        packages:
        - mcap-ros2-support
    ubuntu:
      pip:
        packages:
        - mcap-ros2-support
  python3-pytest:
    alpine:
    - py3-pytest
    arch:
    - python-pytest
    debian:
    - python3-pytest
    fedora:
    - python3-pytest
    freebsd:
    - devel/py-pytest
    gentoo:
    - dev-python/pytest
    nixos:
    - python3Packages.pytest
    openembedded:
    - python3-pytest@openembedded-core
    opensuse:
    - python3-pytest
    osx:
      pip:
        packages:
        - pytest
    rhel:
    - python%{python3_pkgversion}-pytest
    ubuntu:
    - python3-pytest
  python3-rosbags-pip:
    debian:
      pip:
        packages:
        - rosbags
    osx:
      pip:
        packages:
        - rosbags
    ubuntu:
      pip:
        packages:
        - rosbags
  python3-colcon-common-extensions:
    debian:
    - python3-colcon-common-extensions
    fedora:
    - python3-colcon-common-extensions
    rhel:
    - python%{python3_pkgversion}-colcon-common-extensions
    ubuntu:
    - python3-colcon-common-extensions
jazzy/distribution.yaml:
  rclpy:
    repository: rclpy
    release_version: 7.1.11-1
  rcl_interfaces:
    repository: rcl_interfaces
    release_version: 2.0.4-1
  ament_index_python:
    repository: ament_index
    release_version: 1.8.4-1
  rosidl_parser:
    repository: rosidl
    release_version: 4.6.9-1
  builtin_interfaces:
    repository: rcl_interfaces
    release_version: 2.0.4-1
  std_msgs:
    repository: common_interfaces
    release_version: 5.3.8-1
  sensor_msgs:
    repository: common_interfaces
    release_version: 5.3.8-1
  geometry_msgs:
    repository: common_interfaces
    release_version: 5.3.8-1
  visualization_msgs:
    repository: common_interfaces
    release_version: 5.3.8-1
  diagnostic_msgs:
    repository: common_interfaces
    release_version: 5.3.8-1
  rosgraph_msgs:
    repository: rcl_interfaces
    release_version: 2.0.4-1
  std_srvs:
    repository: common_interfaces
    release_version: 5.3.8-1
  vision_msgs:
    repository: vision_msgs
    release_version: 4.1.1-3
  launch_ros:
    repository: launch_ros
    release_version: 0.26.12-1
  launch_xml:
    repository: launch
    release_version: 3.4.11-1
  ros2launch:
    repository: launch_ros
    release_version: 0.26.12-1
# Names that are no rosdep key at that commit (neither rosdep/*.yaml nor jazzy/distribution.yaml
# defines them): the keys an earlier package.xml used, and the Python packages they meant.
not_keys: [python3-threadpoolctl, python3-threadpoolctl-pip, python3-mcap, python3-mcap-pip,
           python3-mcap-ros2-support-pip, python3-zstandard]
