"""stm32_sim_node: a simulated STM32 thruster board on a pseudo-terminal.

Opens a pty pair and keeps a symlink at ``~link_path`` pointing at its slave,
so controller_node opens it exactly like ``/dev/ttyUSB0``. Runs the firmware
rules of docs/protocol.md (neutral after boot until armed, 200 ms watchdog,
hard PWM limits) and publishes the PWM it applies — what the simulator's
thrusters get.

Publishes
    ``~applied`` (usv_docking/ThrustCommand): the applied PWM, on every change
    and at ``~publish_rate``; ``reason`` lists the MCU's fault flags; ``mode`` the
    mode in force (:func:`usv_docking.stm32.mcu_sim.applied_mode`): STOP while
    disarmed, else the mode of the host's latest command.
Subscribes
    ``~host_command_topic`` (str param, ``controller/command``: the controller's
    usv_docking/ThrustCommand in this namespace): only for its mode; the wire carries none.
Parameters
    ``~link_path`` (str, ``/tmp/usv_docking/<node name>/tty``): the stable
    device path; also written back as ``~port`` once the pty is open.
    ``~watchdog_timeout`` (s, 0.2), ``~telemetry_period`` (s, 0.02),
    ``~pwm_neutral`` / ``~pwm_min`` / ``~pwm_max`` (µs, 1500 / 1100 / 1900),
    ``~publish_rate`` (Hz, 50), ``~host_command_timeout`` (s, 0.5: an older host mode is not used).
Services
    ``~unplug``, ``~replug``, ``~reboot`` (std_srvs/Trigger): fault injection.
"""

from __future__ import annotations

import threading

import rospy
from std_srvs.srv import Trigger, TriggerResponse

from usv_docking.msg import ThrustCommand
from usv_docking.nodes.common import param, run_node
from usv_docking.stm32.mcu_sim import McuConfig, McuSim, applied_mode
from usv_docking.stm32.protocol import FAULT_NAMES


class Stm32SimNode:
    def __init__(self):
        default_path = "/tmp/usv_docking%s/tty" % rospy.get_name()
        self.link_path = param("link_path", default_path, str)
        config = McuConfig(
            watchdog_timeout=param("watchdog_timeout", 0.2, float),
            telemetry_period=param("telemetry_period", 0.02, float),
            pwm_neutral=param("pwm_neutral", 1500, int),
            pwm_min=param("pwm_min", 1100, int),
            pwm_max=param("pwm_max", 1900, int),
        )
        rate = param("publish_rate", 50.0, float)
        self.host_timeout = param("host_command_timeout", 0.5, float)
        self.host_lock = threading.Lock()
        self.host_mode, self.host_stamp = None, None
        rospy.Subscriber(rospy.get_param("~host_command_topic", "controller/command"), ThrustCommand,
                         self.on_host_command, queue_size=5)
        self.pub = rospy.Publisher("~applied", ThrustCommand, queue_size=20)
        self.sim = McuSim(self.link_path, config, on_pwm=self.on_pwm)
        path = self.sim.start()
        rospy.set_param("~port", path)
        for name, fn in (("unplug", self.sim.unplug), ("replug", self.sim.replug), ("reboot", self.sim.reboot)):
            rospy.Service("~" + name, Trigger, self._service(name, fn))
        rospy.on_shutdown(self.sim.stop)
        rospy.Timer(rospy.Duration(1.0 / rate), lambda _e: self.publish(*self.sim.applied_pwm), reset=True)
        rospy.loginfo("stm32_sim: simulated STM32 on %s -> %s", path, self.sim.slave_name)

    def _service(self, name, fn):
        def handle(_req):
            fn()
            return TriggerResponse(success=True, message="%s done" % name)
        return handle

    def on_host_command(self, msg):
        with self.host_lock:
            self.host_mode, self.host_stamp = int(msg.mode), rospy.get_time()

    def on_pwm(self, left, right, _now):
        self.publish(left, right)

    def publish(self, left, right):
        faults = self.sim.logic.faults()
        msg = ThrustCommand()
        msg.header.stamp = rospy.Time.now()
        msg.header.frame_id = "base_link"
        with self.host_lock:
            mode, stamp = self.host_mode, self.host_stamp
        age = rospy.get_time() - stamp if stamp is not None else float("inf")
        msg.mode = applied_mode(self.sim.logic.armed, mode, age, self.host_timeout)
        msg.left_pwm, msg.right_pwm = float(left), float(right)
        msg.reason = ",".join(n for bit, n in sorted(FAULT_NAMES.items()) if faults & bit)
        self.pub.publish(msg)


def main():
    run_node("stm32_sim", Stm32SimNode)
