#!/usr/bin/env python3
"""rostest helper: the thruster-board firmware in QEMU, its USART1 on a pty behind a stable symlink.

Builds the firmware (make -C firmware, incremental), boots QEMU's stm32vldiscovery with it
(firmware/qemu_board.py) and keeps ``~link_path`` pointing at the pty, so controller_node
opens it like /dev/ttyUSB0. QEMU logs the firmware's TX bytes to ``~log_path``, which the
check reads as a tap on the TX line. QEMU stops with this node (and dies with it on SIGKILL).
"""

import os
import sys

import rospy

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "firmware"))
from qemu_board import QemuBoard, QemuBoardError  # noqa: E402


def main():
    rospy.init_node("firmware_qemu")
    link_path = rospy.get_param("~link_path")
    log_path = rospy.get_param("~log_path")
    board = QemuBoard(link_path=link_path, log_path=log_path)
    try:
        board.start()
    except QemuBoardError as e:
        rospy.logerr("firmware_qemu: %s", e)
        rospy.set_param("~error", str(e))
        sys.exit(1)
    rospy.on_shutdown(board.stop)
    rospy.set_param("~pty", board.pty)
    rospy.loginfo("firmware_qemu: QEMU stm32vldiscovery running %s, USART1 on %s -> %s",
                  board.elf or "build/firmware/qemu/usv_thruster.elf", link_path, board.pty)
    while not rospy.is_shutdown() and board.running:
        rospy.sleep(0.2)
    if not rospy.is_shutdown():
        rospy.logerr("firmware_qemu: QEMU exited")


if __name__ == "__main__":
    main()
