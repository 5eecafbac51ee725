"""The A2L (ASAM MCD-2 MC, ASAP2 1.71) generated from the slave's address map (docs/xcp.md#the-a2l).

    text = a2l_text(amap, pages, A2lOptions())     # what `eha a2l --out FILE` writes

MEASUREMENT for every field of a measurement region, CHARACTERISTIC for every field of the
calibration segment (VALUE, VAL_BLK with MATRIX_DIM, MAP and CUBOID with fixed axes:
FIX_AXIS_PAR_DIST), a COMPU_METHOD per conversion (units, the ADC channels' own linear
calibration, the energy-manager states as a value table), the MEMORY_SEGMENT of the
calibration data with its two pages, and the XCP IF_DATA (protocol layer, DAQ with its two
events, PAG, XCP_ON_TCP_IP and XCP_ON_CAN) in the syntax of the XCP 1.1 AML (ASAM MCD-1 XCP
V1.1 part 2, the IF_DATA description).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from hil.xcp import slave as sl
from hil.xcp.calibration import REFERENCE_PAGE, WORKING_PAGE, Pages
from hil.xcp.can import CAN_DAQ_EVENTS, MAX_CTO_CAN, MAX_DTO_CAN
from hil.xcp.memory import INT_RANGES, AddressMap, Compu, Field

DEFAULT_TCP_PORT = 5555          # the port XCP on Ethernet is usually served on
DEFAULT_TCP_HOST = "127.0.0.1"
# XCP on CAN identifiers (standard 11-bit): above every frame of hil/eha.dbc (0x010..0x121), so the
# control loop's frames win arbitration over calibration traffic
DEFAULT_CAN_ID_MASTER = 0x7F0    # CMD / STIM: master -> slave
DEFAULT_CAN_ID_SLAVE = 0x7F1     # RES / ERR / EV / DAQ: slave -> master
DEFAULT_CAN_BITRATE = 1_000_000
A2L_NAME = "eha"                 # GET_ID type 1: the file name without path and extension


@dataclass(frozen=True)
class A2lOptions:
    tcp_host: str = DEFAULT_TCP_HOST
    tcp_port: int = DEFAULT_TCP_PORT
    can_id_master: int = DEFAULT_CAN_ID_MASTER
    can_id_slave: int = DEFAULT_CAN_ID_SLAVE
    can_bitrate: int = DEFAULT_CAN_BITRATE
    identification: str = ""     # written into the HEADER (firmware build, constants' hashes)


# The declaration of the IF_DATA XCP this file uses: the part of the XCP 1.1 AML (ASAM MCD-1 XCP
# V1.1 part 2, the IF_DATA description) that the slave's A2L needs, in its structure and
# keywords, so that a tool reads the IF_DATA from the file itself.
A2ML = """    /begin A2ML
      struct Protocol_Layer {
        uint;  /* XCP protocol layer version */
        uint; uint; uint; uint; uint; uint; uint;  /* T1 .. T7, ms */
        uchar;  /* MAX_CTO */
        uint;   /* MAX_DTO */
        enum { "BYTE_ORDER_MSB_LAST" = 0, "BYTE_ORDER_MSB_FIRST" = 1 };
        enum { "ADDRESS_GRANULARITY_BYTE" = 1, "ADDRESS_GRANULARITY_WORD" = 2, "ADDRESS_GRANULARITY_DWORD" = 4 };
        taggedstruct {
          ("OPTIONAL_CMD" enum {
            "GET_COMM_MODE_INFO" = 251, "GET_ID" = 250, "SET_MTA" = 246, "UPLOAD" = 245, "SHORT_UPLOAD" = 244,
            "DOWNLOAD" = 240, "SET_CAL_PAGE" = 235, "GET_CAL_PAGE" = 234, "GET_PAG_PROCESSOR_INFO" = 233,
            "COPY_CAL_PAGE" = 228, "CLEAR_DAQ_LIST" = 227, "SET_DAQ_PTR" = 226, "WRITE_DAQ" = 225,
            "SET_DAQ_LIST_MODE" = 224, "GET_DAQ_LIST_MODE" = 223, "START_STOP_DAQ_LIST" = 222,
            "START_STOP_SYNCH" = 221, "GET_DAQ_CLOCK" = 220, "GET_DAQ_PROCESSOR_INFO" = 218,
            "GET_DAQ_RESOLUTION_INFO" = 217, "GET_DAQ_EVENT_INFO" = 215, "FREE_DAQ" = 214, "ALLOC_DAQ" = 213,
            "ALLOC_ODT" = 212, "ALLOC_ODT_ENTRY" = 211
          })*;
        };
      };
      struct Daq {
        enum { "STATIC" = 0, "DYNAMIC" = 1 };
        uint;   /* MAX_DAQ */
        uint;   /* MAX_EVENT_CHANNEL */
        uchar;  /* MIN_DAQ */
        enum { "OPTIMISATION_TYPE_DEFAULT" = 0, "OPTIMISATION_TYPE_ODT_TYPE_16" = 1,
               "OPTIMISATION_TYPE_ODT_TYPE_32" = 2, "OPTIMISATION_TYPE_ODT_TYPE_64" = 3,
               "OPTIMISATION_TYPE_ODT_TYPE_ALIGNMENT" = 4, "OPTIMISATION_TYPE_MAX_ENTRY_SIZE" = 5 };
        enum { "ADDRESS_EXTENSION_FREE" = 0, "ADDRESS_EXTENSION_ODT" = 1, "ADDRESS_EXTENSION_DAQ" = 3 };
        enum { "IDENTIFICATION_FIELD_TYPE_ABSOLUTE" = 0, "IDENTIFICATION_FIELD_TYPE_RELATIVE_BYTE" = 1,
               "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD" = 2, "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD_ALIGNED" = 3 };
        enum { "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE" = 1, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_WORD" = 2,
               "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DWORD" = 4, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DLONG" = 8 };
        uchar;  /* MAX_ODT_ENTRY_SIZE_DAQ */
        enum { "NO_OVERLOAD_INDICATION" = 0, "OVERLOAD_INDICATION_PID" = 1, "OVERLOAD_INDICATION_EVENT" = 2 };
        taggedstruct {
          "PRESCALER_SUPPORTED";
          "RESUME_SUPPORTED";
          block "TIMESTAMP_SUPPORTED" struct {
            uint;  /* TIMESTAMP_TICKS */
            enum { "NO_TIME_STAMP" = 0, "SIZE_BYTE" = 1, "SIZE_WORD" = 2, "SIZE_DWORD" = 4 };
            enum { "UNIT_1NS" = 0, "UNIT_10NS" = 1, "UNIT_100NS" = 2, "UNIT_1US" = 3, "UNIT_10US" = 4,
                   "UNIT_100US" = 5, "UNIT_1MS" = 6, "UNIT_10MS" = 7, "UNIT_100MS" = 8, "UNIT_1S" = 9 };
            taggedstruct { "TIMESTAMP_FIXED"; };
          };
          (block "EVENT" struct {
            char[101];  /* EVENT_CHANNEL_NAME */
            char[9];    /* EVENT_CHANNEL_SHORT_NAME */
            uint;       /* EVENT_CHANNEL_NUMBER */
            enum { "DAQ" = 1, "STIM" = 2, "DAQ_STIM" = 3 };
            uchar;      /* MAX_DAQ_LIST */
            uchar;      /* EVENT_CHANNEL_TIME_CYCLE */
            uchar;      /* EVENT_CHANNEL_TIME_UNIT */
            uchar;      /* EVENT_CHANNEL_PRIORITY */
          })*;
        };
      };
      struct Pag {
        uchar;  /* MAX_SEGMENTS */
        taggedstruct { "FREEZE_SUPPORTED"; };
      };
      struct Segment {
        uchar;  /* SEGMENT_NUMBER */
        uchar;  /* number of pages */
        uchar;  /* ADDRESS_EXTENSION */
        uchar;  /* COMPRESSION_METHOD */
        uchar;  /* ENCRYPTION_METHOD */
        taggedstruct {
          (block "PAGE" struct {
            uchar;  /* PAGE_NUMBER */
            enum { "ECU_ACCESS_NOT_ALLOWED" = 0, "ECU_ACCESS_WITHOUT_XCP_ONLY" = 1,
                   "ECU_ACCESS_WITH_XCP_ONLY" = 2, "ECU_ACCESS_DONT_CARE" = 3 };
            enum { "XCP_READ_ACCESS_NOT_ALLOWED" = 0, "XCP_READ_ACCESS_WITHOUT_ECU_ONLY" = 1,
                   "XCP_READ_ACCESS_WITH_ECU_ONLY" = 2, "XCP_READ_ACCESS_DONT_CARE" = 3 };
            enum { "XCP_WRITE_ACCESS_NOT_ALLOWED" = 0, "XCP_WRITE_ACCESS_WITHOUT_ECU_ONLY" = 1,
                   "XCP_WRITE_ACCESS_WITH_ECU_ONLY" = 2, "XCP_WRITE_ACCESS_DONT_CARE" = 3 };
            taggedstruct { "INIT_SEGMENT" uchar; };
          })*;
        };
      };
      block "IF_DATA" taggedunion if_data {
        "XCP" struct {
          taggedstruct {
            block "PROTOCOL_LAYER" struct Protocol_Layer;
            block "SEGMENT" struct Segment;
            block "DAQ" struct Daq;
            block "PAG" struct Pag;
            block "XCP_ON_TCP_IP" struct {
              uint;  /* XCP on TCP_IP version */
              uint;  /* PORT */
              taggedunion { "HOST_NAME" char[256]; "ADDRESS" char[256]; };
            };
            block "XCP_ON_CAN" struct {
              uint;  /* XCP on CAN version */
              taggedstruct {
                "CAN_ID_BROADCAST" ulong;
                "CAN_ID_MASTER" ulong;
                "CAN_ID_SLAVE" ulong;
                "BAUDRATE" ulong;
                "SAMPLE_POINT" uchar;
                "MAX_DLC_REQUIRED";
                block "PROTOCOL_LAYER" struct Protocol_Layer;
                block "DAQ" struct Daq;
              };
            };
          };
        };
      };
    /end A2ML"""


def _q(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _num(v: float) -> str:
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(float(v))


def _limits(f: Field) -> tuple[float, float]:
    lo, hi = f.phys_limits
    return lo, hi


def _compu_methods(fields: list[Field]) -> list[Compu]:
    seen: dict[str, Compu] = {}
    for f in fields:
        c = f.compu
        if c.name in seen and seen[c.name] != c:
            raise ValueError(f"two conversions named {c.name}")
        seen[c.name] = c
    return list(seen.values())


def _compu_block(c: Compu) -> list[str]:
    out = []
    if c.kind == "tab_verb":
        out.append(f'    /begin COMPU_METHOD {c.name} "" TAB_VERB "%12.0" {_q(c.unit)}')
        out.append(f"      COMPU_TAB_REF {c.name}_TAB")
        out.append("    /end COMPU_METHOD")
        out.append(f'    /begin COMPU_VTAB {c.name}_TAB "" TAB_VERB {len(c.table)}')
        for raw, text in c.table:
            out.append(f"      {raw} {_q(text)}")
        out.append("    /end COMPU_VTAB")
    elif c.kind == "linear":
        out.append(f'    /begin COMPU_METHOD {c.name} "" LINEAR "%12.6" {_q(c.unit)}')
        out.append(f"      COEFFS_LINEAR {_num(c.a)} {_num(c.b)}")
        out.append("    /end COMPU_METHOD")
    else:
        out.append(f'    /begin COMPU_METHOD {c.name} "" IDENTICAL "%12.6" {_q(c.unit)}')
        out.append("    /end COMPU_METHOD")
    return out


def _measurement(addr: int, f: Field) -> list[str]:
    if f.dtype == "FLOAT32_IEEE":
        lo, hi = -3.4e38, 3.4e38
    else:
        a, b = INT_RANGES[f.dtype]
        lo, hi = sorted((f.compu.raw_to_phys(a), f.compu.raw_to_phys(b)))
    out = [f"    /begin MEASUREMENT {f.name} {_q(f.description)}",
           f"      {f.dtype} {f.compu.name} 0 0 {_num(lo)} {_num(hi)}",
           f"      ECU_ADDRESS 0x{addr:08X}",
           "      ECU_ADDRESS_EXTENSION 0x0"]
    if f.compu.unit:
        out.append(f"      PHYS_UNIT {_q(f.compu.unit)}")
    out.append("    /end MEASUREMENT")
    return out


def _characteristic(addr: int, f: Field) -> list[str]:
    lo, hi = _limits(f)
    out = [f"    /begin CHARACTERISTIC {f.name} {_q(f.description)}",
           f"      {f.kind} 0x{addr:08X} RL_{f.dtype} 0 {f.compu.name} {_num(lo)} {_num(hi)}"]
    if f.kind == "VAL_BLK":
        dims = list(f.dims) + [1] * (3 - len(f.dims))
        out.append(f"      MATRIX_DIM {' '.join(str(d) for d in dims[:3])}")
    for ax in f.axes:
        last = ax.offset + ax.distance * (ax.count - 1)
        # FIX_AXIS_PAR_DIST takes raw integers: axis point i is raw i, its conversion makes it
        # offset + i * distance
        out += ["      /begin AXIS_DESCR",
                f"        FIX_AXIS NO_INPUT_QUANTITY CM_Axis_{ax.name} {ax.count} {_num(ax.offset)} {_num(last)}",
                f"        FIX_AXIS_PAR_DIST 0 1 {ax.count}",
                "      /end AXIS_DESCR"]
    if f.compu.unit:
        out.append(f"      PHYS_UNIT {_q(f.compu.unit)}")
    out.append("    /end CHARACTERISTIC")
    return out


_OPTIONAL_CMDS = ("GET_COMM_MODE_INFO", "GET_ID", "SET_MTA", "UPLOAD", "SHORT_UPLOAD", "DOWNLOAD", "SET_CAL_PAGE",
                  "GET_CAL_PAGE", "GET_PAG_PROCESSOR_INFO", "COPY_CAL_PAGE", "CLEAR_DAQ_LIST", "SET_DAQ_PTR",
                  "WRITE_DAQ", "SET_DAQ_LIST_MODE", "GET_DAQ_LIST_MODE", "START_STOP_DAQ_LIST", "START_STOP_SYNCH",
                  "GET_DAQ_CLOCK", "GET_DAQ_PROCESSOR_INFO", "GET_DAQ_RESOLUTION_INFO", "GET_DAQ_EVENT_INFO",
                  "FREE_DAQ", "ALLOC_DAQ", "ALLOC_ODT", "ALLOC_ODT_ENTRY")


def _protocol_layer(indent: str, max_cto: int, max_dto: int) -> list[str]:
    out = [f"{indent}/begin PROTOCOL_LAYER",
           f"{indent}  0x0101 2000 2000 0 0 0 0 0",
           f"{indent}  {max_cto} {max_dto} BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE"]
    out += [f"{indent}  OPTIONAL_CMD {c}" for c in _OPTIONAL_CMDS]
    return out + [f"{indent}/end PROTOCOL_LAYER"]


def _daq(indent: str, max_odt_entry: int, events: frozenset[int]) -> list[str]:
    """The DAQ block; an event outside `events` takes no DAQ list (MAX_DAQ_LIST 0), as the slave
    answers GET_DAQ_EVENT_INFO on that transport."""
    out = [f"{indent}/begin DAQ",
           f"{indent}  DYNAMIC {sl.MAX_DAQ} {len(sl.EVENTS)} 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE",
           f"{indent}  IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {max_odt_entry}",
           f"{indent}  NO_OVERLOAD_INDICATION",
           f"{indent}  PRESCALER_SUPPORTED",
           f"{indent}  /begin TIMESTAMP_SUPPORTED 1 SIZE_DWORD UNIT_1US /end TIMESTAMP_SUPPORTED"]
    for ev in sl.EVENTS:
        short = ev.name.replace("_", "")[:8]
        lists = "0xFF" if ev.number in events else "0"
        out.append(f"{indent}  /begin EVENT {_q(ev.name)} {_q(short)} {ev.number} DAQ {lists} {ev.cycle_ms} 6 "
                   f"{ev.priority} /end EVENT")
    return out + [f"{indent}/end DAQ"]


def _if_data_xcp(opt: A2lOptions) -> list[str]:
    """The module's IF_DATA XCP: the protocol layer and DAQ of XCP on TCP, and in XCP_ON_CAN the
    transport's own: 8-byte packets and DAQ on the 10 ms event only (docs/xcp.md#xcp-on-can)."""
    all_events = frozenset(ev.number for ev in sl.EVENTS)
    out = ["    /begin IF_DATA XCP"]
    out += _protocol_layer("      ", sl.MAX_CTO, sl.MAX_DTO)
    out += _daq("      ", min(sl.MAX_ODT_ENTRY_SIZE, sl.MAX_DTO - 1), all_events)
    out += ["      /begin PAG 0x01 /end PAG",
            f"      /begin XCP_ON_TCP_IP 0x0100 {opt.tcp_port} ADDRESS {_q(opt.tcp_host)} /end XCP_ON_TCP_IP",
            f"      /begin XCP_ON_CAN 0x0100 CAN_ID_MASTER 0x{opt.can_id_master:X} CAN_ID_SLAVE "
            f"0x{opt.can_id_slave:X} BAUDRATE {opt.can_bitrate} MAX_DLC_REQUIRED"]
    out += _protocol_layer("        ", MAX_CTO_CAN, MAX_DTO_CAN)
    out += _daq("        ", min(sl.MAX_ODT_ENTRY_SIZE, MAX_DTO_CAN - 1), CAN_DAQ_EVENTS)
    out += ["      /end XCP_ON_CAN",
            "    /end IF_DATA"]
    return out


def a2l_text(amap: AddressMap, pages: Pages, opt: A2lOptions = A2lOptions()) -> str:
    cal = pages.region
    working_ecu = "ECU_ACCESS_DONT_CARE" if pages.binding.reads_working_page else "ECU_ACCESS_NOT_ALLOWED"
    out = ["ASAP2_VERSION 1 71",
           '/begin PROJECT EHA_HIL "EHA suspension controller: firmware measured and calibrated over XCP"',
           f'  /begin HEADER {_q(opt.identification or "generated by eha a2l")}',
           '    VERSION "1"',
           "  /end HEADER",
           '  /begin MODULE EHA_CONTROLLER "the controller firmware (firmware_py and firmware_c share this map)"',
           A2ML,
           '    /begin MOD_COMMON ""',
           "      BYTE_ORDER MSB_LAST",
           "      ALIGNMENT_BYTE 1",
           "      ALIGNMENT_WORD 2",
           "      ALIGNMENT_LONG 4",
           "      ALIGNMENT_FLOAT32_IEEE 4",
           "      ALIGNMENT_INT64 8",
           "      ALIGNMENT_FLOAT64_IEEE 8",
           "    /end MOD_COMMON"]
    out += _if_data_xcp(opt)
    out += ['    /begin MOD_PAR ""']
    epk = amap.by_name.get("epk")
    if epk is not None:
        out += [f"      EPK {_q(bytes(epk.reader(None)).decode())}", f"      ADDR_EPK 0x{epk.base:08X}"]
    for r in amap.regions:
        if r is cal or r is epk:
            continue
        out += [f'      /begin MEMORY_SEGMENT {r.name} "measurements: {r.name}" VARIABLES RAM INTERN '
                f"0x{r.base:08X} 0x{r.size:X} -1 -1 -1 -1 -1 /end MEMORY_SEGMENT"]
    out += [f'      /begin MEMORY_SEGMENT {cal.name} "calibration data: page 0 reference (flash), page 1 working '
            f'(RAM)"',
            f"        DATA FLASH INTERN 0x{cal.base:08X} 0x{cal.size:X} -1 -1 -1 -1 -1",
            "        /begin IF_DATA XCP",
            "          /begin SEGMENT 0 2 0 0 0",
            f"            /begin PAGE {REFERENCE_PAGE} ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE "
            f"XCP_WRITE_ACCESS_NOT_ALLOWED /end PAGE",
            f"            /begin PAGE {WORKING_PAGE} {working_ecu} XCP_READ_ACCESS_DONT_CARE "
            f"XCP_WRITE_ACCESS_DONT_CARE /end PAGE",
            "          /end SEGMENT",
            "        /end IF_DATA",
            "      /end MEMORY_SEGMENT",
            "    /end MOD_PAR"]
    fields = [f for _r, f in amap.fields() if f.kind != "EPK"]
    for c in _compu_methods(fields):
        out += _compu_block(c)
    axes = {ax.name: ax for f in fields for ax in f.axes}
    for ax in axes.values():
        out += _compu_block(Compu(f"CM_Axis_{ax.name}", "linear", ax.unit, a=ax.distance, b=ax.offset))
    for dtype in sorted({f.dtype for f in fields if f.kind != "MEASUREMENT"}):
        out += [f"    /begin RECORD_LAYOUT RL_{dtype}", f"      FNC_VALUES 1 {dtype} ROW_DIR DIRECT",
                "    /end RECORD_LAYOUT"]
    for r, f in amap.fields():
        if f.kind == "EPK":
            continue
        addr = r.base + f.offset
        out += _measurement(addr, f) if f.kind == "MEASUREMENT" else _characteristic(addr, f)
    out += ["  /end MODULE", "/end PROJECT", ""]
    return "\n".join(out)


def a2l_sha256(amap: AddressMap, pages: Pages) -> str:
    """GET_ID type 0x80: the SHA-256 of the A2L `eha a2l` writes with its default options (the
    map, its conversions and pages; the transport's defaults)."""
    return hashlib.sha256(a2l_text(amap, pages).encode()).hexdigest()
