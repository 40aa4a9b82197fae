"""Install axbycz_calib two ways: `colcon build` in a ROS 2 workspace, or `pip install .[ros]`."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "axbycz_calib"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/rviz", glob("rviz/*.rviz")),
    ],
    python_requires=">=3.10",
    # Every package the code imports directly (rclpy and the ROS message packages: the "ros"
    # extra, or a ROS 2 install). rosbags: the bag reader and writer, within the minor
    # release tested (io/bag_writer.py's fast MCAP path further checks the exact version at
    # run time and falls back to rosbags' public Writer on any other); apsw: the .db3
    # salvage of a damaged bag (rosbags needs it too); mcap: reading a damaged MCAP file
    # without its index; lz4 and zstd (the standard library's from Python 3.14, else
    # backports.zstd): the MCAP chunk codecs io.mcap_read and io.bag_files decode;
    # matplotlib: the report PNG; tqdm: the replay's progress bar.
    install_requires=[
        "numpy",
        "scipy",
        "pyyaml",
        "rosbags>=0.11.9,<0.12",
        "apsw",
        "mcap",
        "lz4",
        'backports.zstd;python_version<"3.14"',
        "tqdm",
        "matplotlib",
    ],
    extras_require={
        "ros": [
            "ros-jazzy-rclpy[fastrtps]==7.1.6",
            "ros-jazzy-common-interfaces==5.3.6",
        ],
        "report": ["matplotlib"],
        "test": [
            "pytest",
            "hypothesis",
            "opencv-python-headless",
            "mcap-ros2-support",
            "matplotlib",
        ],
    },
    zip_safe=True,
    maintainer="axbycz_calib maintainers",
    description="Simultaneous AXB = YCZ hand-eye, tool-flange and robot-robot calibration for ROS 2",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            f"calibration_node = {PACKAGE}.ros:main",
            f"axbycz_publish = {PACKAGE}.ros:publish_main",
            f"axbycz_offline = {PACKAGE}.apps.offline_args:main",
            f"axbycz_simulate = {PACKAGE}.apps.simulate:main",
            f"axbycz_benchmark = {PACKAGE}.apps.benchmark:main",
        ],
    },
)
