"""rocket_ads: attitude reconstruction and in-flight calibration for spinning sounding rockets.

An ament_python package: ``colcon build`` installs the node executables into
``lib/rocket_ads`` (see setup.cfg) so ``ros2 run rocket_ads <exe>`` finds them; a plain
``pip install .`` puts the ``rocket-ads`` command on PATH.
"""

from glob import glob

from setuptools import find_packages, setup

package_name = "rocket_ads"

# Executables and the functions they call.  The colcon layout test checks that each of these
# lands in lib/rocket_ads of an install and resolves through ament_index_python.
CONSOLE_SCRIPTS = [
    "rocket-ads = rocket_ads.cli:main",
    "player = rocket_ads.nodes.player:main",
    "smoother = rocket_ads.nodes.smoother:main",
    "estimator = rocket_ads.nodes.estimator:main",
    "simulator = rocket_ads.nodes.simulator:main",
]

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=[package_name, package_name + ".*"]),
    package_data={package_name: ["py.typed", "msg/*.msg"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/scenarios", glob("config/scenarios/*.yaml")),
        ("share/" + package_name + "/config/examples", glob("config/examples/*")),
        ("share/" + package_name + "/msg", glob("rocket_ads/msg/*.msg")),
    ],
    install_requires=[
        "setuptools",
        "numpy",
        "scipy",
        "rosbags",
        "ppigrf",
        "matplotlib",
        "pyyaml",
        "numba",
    ],
    zip_safe=True,
    maintainer="rocket_ads developers",
    maintainer_email="rocket-ads@example.org",
    description="Attitude reconstruction and in-flight calibration for spinning sounding rockets",
    license="Apache-2.0",
    tests_require=["pytest"],
    python_requires=">=3.11",
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
