"""The few CiA 301/402 signals the stall logic reads, defined once (pure, no ROS, no bus).

:mod:`canfield_ros.core.stall_detector` judges a motor from its drive's feedback; these
are the codes and bits it looks at. :mod:`canfield_ros.fieldbus.canopen_protocol`, the
whole protocol, takes them from here, so both layers agree by construction.
"""
from __future__ import annotations

__all__ = ['EMCY_FOLLOWING_ERROR', 'EMCY_MOTOR_BLOCKED', 'CW_HALT_BIT', 'SW_FOLLOWING_ERROR']

#: EMCY error code 0x8611: following error (CiA 402).
EMCY_FOLLOWING_ERROR = 0x8611
#: EMCY error code 0x7121: motor blocked (CiA 402).
EMCY_MOTOR_BLOCKED = 0x7121
#: Controlword bit 8: halt.
CW_HALT_BIT = 0x100
#: Statusword bit 13 in cyclic synchronous position mode: following error.
SW_FOLLOWING_ERROR = 1 << 13
