"""XCP protocol-layer constants (ASAM MCD-1 XCP V1.1, part 2 "Protocol Layer Specification";
the command codes of its section 1.6, the error codes of its section 1.7.3.1, the packet
identifiers of its section 1.5).

Only what the slave in hil.xcp.slave implements or answers is named here; docs/xcp.md lists
the commands, the error code of every refusal and the identification types.
"""

from __future__ import annotations

# -- packet identifiers (slave -> master) ------------------------------------------------------
PID_RES = 0xFF   # positive response
PID_ERR = 0xFE   # error packet
PID_EV = 0xFD    # event packet
PID_DAQ_MAX = 0xFB  # DAQ data transfer objects use PIDs 0x00..0xFB

# -- commands (master -> slave) ----------------------------------------------------------------
CONNECT = 0xFF
DISCONNECT = 0xFE
GET_STATUS = 0xFD
SYNCH = 0xFC
GET_COMM_MODE_INFO = 0xFB
GET_ID = 0xFA
SET_MTA = 0xF6
UPLOAD = 0xF5
SHORT_UPLOAD = 0xF4
DOWNLOAD = 0xF0
SHORT_DOWNLOAD = 0xED
SET_CAL_PAGE = 0xEB
GET_CAL_PAGE = 0xEA
GET_PAG_PROCESSOR_INFO = 0xE9
COPY_CAL_PAGE = 0xE4
CLEAR_DAQ_LIST = 0xE3
SET_DAQ_PTR = 0xE2
WRITE_DAQ = 0xE1
SET_DAQ_LIST_MODE = 0xE0
GET_DAQ_LIST_MODE = 0xDF
START_STOP_DAQ_LIST = 0xDE
START_STOP_SYNCH = 0xDD
GET_DAQ_CLOCK = 0xDC
GET_DAQ_PROCESSOR_INFO = 0xDA
GET_DAQ_RESOLUTION_INFO = 0xD9
GET_DAQ_EVENT_INFO = 0xD7
FREE_DAQ = 0xD6
ALLOC_DAQ = 0xD5
ALLOC_ODT = 0xD4
ALLOC_ODT_ENTRY = 0xD3

COMMAND_NAMES = {v: k for k, v in dict(globals()).items()
                 if isinstance(v, int) and k.isupper() and not k.startswith(("PID_", "ERR_"))}

# -- error codes (the second byte of an error packet) -----------------------------------------
ERR_CMD_SYNCH = 0x00
ERR_CMD_BUSY = 0x10
ERR_DAQ_ACTIVE = 0x11
ERR_CMD_UNKNOWN = 0x20
ERR_CMD_SYNTAX = 0x21
ERR_OUT_OF_RANGE = 0x22
ERR_WRITE_PROTECTED = 0x23
ERR_ACCESS_DENIED = 0x24
ERR_ACCESS_LOCKED = 0x25
ERR_PAGE_NOT_VALID = 0x26
ERR_MODE_NOT_VALID = 0x27
ERR_SEGMENT_NOT_VALID = 0x28
ERR_SEQUENCE = 0x29
ERR_DAQ_CONFIG = 0x2A
ERR_MEMORY_OVERFLOW = 0x30
ERR_GENERIC = 0x31
ERR_RESOURCE_TEMPORARY_NOT_ACCESSIBLE = 0x33

ERROR_NAMES = {v: k for k, v in dict(globals()).items() if k.startswith("ERR_")}

# -- CONNECT / GET_STATUS bits -----------------------------------------------------------------
RESOURCE_CAL_PAG = 0x01
RESOURCE_DAQ = 0x04
COMM_MODE_OPTIONAL = 0x80       # GET_COMM_MODE_INFO gives more
SESSION_DAQ_RUNNING = 0x40

# -- SET_CAL_PAGE / GET_CAL_PAGE modes ---------------------------------------------------------
CAL_PAGE_ECU = 0x01
CAL_PAGE_XCP = 0x02
CAL_PAGE_ALL = 0x80

# -- DAQ ----------------------------------------------------------------------------------------
DAQ_MODE_DIRECTION_STIM = 0x02
DAQ_MODE_TIMESTAMP = 0x10
DAQ_MODE_PID_OFF = 0x20
DAQ_MODE_RUNNING = 0x40          # GET_DAQ_LIST_MODE only
DAQ_MODE_SELECTED = 0x01         # GET_DAQ_LIST_MODE only (bit 0: SELECTED)
DAQ_PROP_DYNAMIC = 0x01
DAQ_PROP_PRESCALER = 0x02
DAQ_PROP_TIMESTAMP = 0x10
DAQ_KEY_ABSOLUTE_ODT = 0x00      # identification field: absolute ODT number (1-byte PID)
TIMESTAMP_SIZE_DWORD = 0x04
TIMESTAMP_UNIT_1US = 0x03
EVENT_TIME_UNIT_1MS = 6
EVENT_PROP_DAQ = 0x04
EVENT_CONSISTENCY_EVENT = 0x80   # bits 7..6 = 10: consistent over the whole event channel

PROTOCOL_LAYER_VERSION = 0x01    # XCP 1.x
TRANSPORT_LAYER_VERSION = 0x01
DRIVER_VERSION = 0x10            # GET_COMM_MODE_INFO: this slave's driver version 1.0
