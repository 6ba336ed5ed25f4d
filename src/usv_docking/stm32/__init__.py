"""The STM32 thruster board: wire protocol, host-side serial link, and a simulated board on a pty.

No rospy here. :mod:`.protocol` needs only the standard library; :mod:`.link`
needs pyserial (imported only when :mod:`.link` is); :mod:`.mcu_sim` needs
a POSIX pty. docs/protocol.md is the byte-level specification.
"""

from __future__ import annotations

from usv_docking.stm32.protocol import (
    FAULT_LINK_TIMEOUT,
    FAULT_NOT_ARMED,
    FAULT_PWM_CLAMPED,
    FAULT_RX_ERROR,
    FAULT_UNDERVOLTAGE,
    MSG_COMMAND,
    MSG_TELEMETRY,
    PROTOCOL_VERSION,
    CommandFrame,
    Decoder,
    DecoderStats,
    ProtocolError,
    Stm32Error,
    TelemetryFrame,
    cobs_decode,
    cobs_encode,
    crc32,
    decode_frame,
    encode,
)

__all__ = [
    "FAULT_LINK_TIMEOUT",
    "FAULT_NOT_ARMED",
    "FAULT_PWM_CLAMPED",
    "FAULT_RX_ERROR",
    "FAULT_UNDERVOLTAGE",
    "MSG_COMMAND",
    "MSG_TELEMETRY",
    "PROTOCOL_VERSION",
    "CommandFrame",
    "Decoder",
    "DecoderStats",
    "ProtocolError",
    "Stm32Error",
    "TelemetryFrame",
    "cobs_decode",
    "cobs_encode",
    "crc32",
    "decode_frame",
    "encode",
]
