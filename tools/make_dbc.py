#!/usr/bin/env python3
"""Write ``tendon_actuator_driver/data/tendon_actuator.dbc`` (protocol v2), nodes 1..8.

Classic frames and, marked ``VFrameFormat`` StandardCAN_FD with ``CANFD_BRS`` 1, the
frames of an FD bus: SETPOINT_FD of FD group 0 (nodes 1..16; the DBC's boards are 1..8)
and STATUS_GROUP of groups 0 and 1.

The layouts below are written from ``doc/can_protocol.md``, not read from the codec, so
that ``test/test_protocol.py`` checking the codec against this DBC with cantools checks
two independent statements of the protocol. Run after changing the document:

    python3 tools/make_dbc.py
"""

from __future__ import annotations

from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / 'tendon_actuator_driver' / 'data' / \
    'tendon_actuator.dbc'
NODES = range(1, 9)
DUTY = 1.0 / 2048
DUTY_RANGE = '[-0.99951171875|0.99951171875]'

KEYS = [(1, 'WATCHDOG_TIMEOUT_MS'), (2, 'DUTY_LIMIT'), (3, 'CURRENT_LIMIT_A'),
        (4, 'STATUS_PERIOD_US'), (5, 'HEARTBEAT_PERIOD_MS'), (6, 'CONTROL_PERIOD_MS'),
        (7, 'FRAME_FORMAT'),
        (16, 'KP'), (17, 'KI'), (18, 'KD'), (19, 'KFF'), (20, 'KV'), (21, 'D_FILTER_S'),
        (22, 'I_LIMIT'), (23, 'I_BAND_N'), (24, 'SETPOINT_RATE_N_S'),
        (25, 'LOAD_CELL_GAIN_N_V'), (26, 'LOAD_CELL_OFFSET_V'), (27, 'SPOOL_RADIUS_M'),
        (28, 'KS_SLOPE'), (29, 'I_BAND_REL'), (30, 'ADAPT_FF'), (31, 'ADAPT_RANGE'),
        (32, 'SP_HOLD_MS'), (33, 'SP_ACTION'),
        (34, 'SP_RAMP_N_S'), (35, 'ADAPT_RATE_PER_S'),
        (124, 'IDENTIFY'), (126, 'CLEAR_FAULTS'), (127, 'COMMIT')]
RESULTS = [(0, 'OK'), (1, 'UNKNOWN_KEY'), (2, 'OUT_OF_RANGE'), (3, 'COMMIT_MISMATCH')]
STATES = [(0, 'BOOT'), (1, 'UNCONFIGURED'), (2, 'READY'), (3, 'ENABLED'), (4, 'FAULT')]


def sig(name, start, length, signed=False, scale=1, offset=0, lo=None, hi=None, unit='',
        rx='DRIVER'):
    if lo is None:
        lo = -(1 << (length - 1)) * scale if signed else 0
        hi = ((1 << (length - 1)) - 1) * scale if signed else ((1 << length) - 1) * scale
    return (f' SG_ {name} : {start}|{length}@1{"-" if signed else "+"} ({scale:.17g},{offset}) '
            f'[{lo:.17g}|{hi:.17g}] "{unit}" {rx}')


STATUS_SIGNALS = [  # name, start, length, signed, scale, lo, hi, unit (doc: STATUS)
    ('LoadCell', 0, 16, False, 5 / 65536, 0, 65535 * 5 / 65536, 'V'),
    ('HallAngle', 16, 14, False, 6.283185307179586 / 16384, 0,
     16383 * 6.283185307179586 / 16384, 'rad'),
    ('HallError', 30, 1, False, 1, None, None, ''),
    ('MotorCurrent', 32, 12, True, 0.01, -20.48, 20.47, 'A'),
    ('Turns', 44, 8, False, 1, None, None, ''),
    ('FlagEnabled', 52, 1, False, 1, None, None, ''),
    ('FlagWatchdog', 53, 1, False, 1, None, None, ''),
    ('FlagFault', 54, 1, False, 1, None, None, ''),
    ('FlagConfigured', 55, 1, False, 1, None, None, ''),
    ('FlagLimit', 56, 1, False, 1, None, None, ''),
    ('FlagTension', 57, 1, False, 1, None, None, ''),
    ('Counter', 58, 6, False, 1, None, None, ''),
]
FD_FRAME = 14  # VFrameFormat StandardCAN_FD
FD_SLOTS = 16
FD_SLOT_BITS = 14


def status_signals(suffix='', at=0, rx='DRIVER'):
    return [sig(f'{n}{suffix}', at + b, w, signed=sg, scale=sc, lo=lo, hi=hi, unit=u, rx=rx)
            for n, b, w, sg, sc, lo, hi, u in STATUS_SIGNALS]


def fd_messages(msgs, comments, cycle, fd_ids):
    """SETPOINT_FD of FD group 0 and STATUS_GROUP of groups 0 and 1 (doc: CAN FD)."""
    rx = [f'BOARD_{s + 1}' if s + 1 in NODES else 'Vector__XXX' for s in range(FD_SLOTS)]
    lines = [f'BO_ {0x120} SETPOINT_FD_G0: 32 DRIVER']
    for s in range(FD_SLOTS):
        at = FD_SLOT_BITS * s
        lines += [sig(f'Value{s}', at, 12, rx=rx[s]), sig(f'Enable{s}', at + 12, 1, rx=rx[s]),
                  sig(f'DutyMode{s}', at + 13, 1, rx=rx[s])]
    lines.append(sig('Counter', FD_SLOTS * FD_SLOT_BITS, 8,
                     rx=','.join(f'BOARD_{k}' for k in NODES)))
    msgs.append(lines)
    comments.append('CM_ BO_ 288 "FD setpoint command of nodes 1..16 (slot s is node 1+s): '
                    'per slot a 12-bit value at bit 14*s, Enable at 14*s+12, DutyMode at '
                    '14*s+13, as in SETPOINT_CMD; Counter at 224, bits 232..255 reserved, 0. '
                    'CAN FD with BRS, 32 bytes.";')
    fd_ids.append(0x120)
    for g in range(2):
        mid = 0x1C0 + g
        lines = [f'BO_ {mid} STATUS_GROUP_G{g}: 32 BOARD_{4 * g + 1}']
        for s in range(4):
            lines += status_signals(str(s), 64 * s)
            lines.append(sig(f'Valid{s}', 64 * s + 31, 1))
        msgs.append(lines)
        comments.append(f'CM_ BO_ {mid} "Status of nodes {4 * g + 1}..{4 * g + 4} from one '
                        'board driving all four: slot s is bytes 8*s..8*s+7, the STATUS '
                        'layout of node 4*group+1+s with bit 31 (Valid) set; an empty slot is '
                        'all zero. CAN FD with BRS, 32 bytes.";')
        cycle.append((mid, 1))
        fd_ids.append(mid)


def main() -> None:
    msgs, comments, cycle, vals, valtypes = [], [], [], [], []
    boards = ' '.join(f'BOARD_{k}' for k in NODES)
    for g in range(2):
        rx = [f'BOARD_{4 * g + s + 1}' for s in range(4)]
        lines = [f'BO_ {0x100 + g} DUTY_CMD_G{g}: 8 DRIVER']
        lines += [f' SG_ Duty{s} : {12 * s}|12@1- ({DUTY},0) {DUTY_RANGE} "" {rx[s]}'
                  for s in range(4)]
        lines += [sig(f'Enable{s}', 48 + s, 1, rx=rx[s]) for s in range(4)]
        lines.append(sig('Counter', 56, 8, rx=','.join(rx)))
        msgs.append(lines)
        comments.append(f'CM_ BO_ {0x100 + g} "Duty command of nodes {4 * g + 1}..{4 * g + 4} '
                        f'(slot s is node {4 * g + 1}+s); bits 52..55 reserved, 0; duty count '
                        '-2048 invalid.";')
        cycle.append((0x100 + g, 1))
        lines = [f'BO_ {0x110 + g} SETPOINT_CMD_G{g}: 8 DRIVER']
        lines += [sig(f'Value{s}', 12 * s, 12, rx=rx[s]) for s in range(4)]
        lines += [sig(f'DutyMode{s}', 52 + s, 1, rx=rx[s]) for s in range(4)]
        lines += [sig(f'Enable{s}', 48 + s, 1, rx=rx[s]) for s in range(4)]
        lines.append(sig('Counter', 56, 8, rx=','.join(rx)))
        msgs.append(lines)
        comments.append(f'CM_ BO_ {0x110 + g} "Setpoint command of nodes {4 * g + 1}..'
                        f'{4 * g + 4}: per slot s a 12-bit value at bit 12*s, Enable at 48+s, '
                        'DutyMode at 52+s; DutyMode 0: value = tension, 0.1 N per count, '
                        'unsigned; 1: value = signed 12-bit duty, counts/2048 (-2048 invalid); '
                        'the DBC gives the raw 12 bits.";')
    for k in NODES:
        b = f'BOARD_{k}'
        msgs.append([f'BO_ {0x180 + k} STATUS_N{k}: 8 {b}'] + status_signals())
        comments.append(f'CM_ BO_ {0x180 + k} "Cyclic status of node {k}; bit 31 reserved, 0. '
                        'Multi-turn angle in counts = Turns*16384 + HallAngle counts (Turns '
                        'wraps at 256). MotorCurrent -2048 = out of range. On an FD bus the '
                        'same frame is sent FD with BRS (FRAME_FORMAT 1).";')
        cycle.append((0x180 + k, 1))
        msgs.append([f'BO_ {0x280 + k} CONTROL_N{k}: 8 {b}'] + [
            f' SG_ {n} : {12 * i}|12@1- ({DUTY},0) {DUTY_RANGE} "" DRIVER'
            for i, n in enumerate(('TermP', 'TermI', 'TermD', 'TermDamping', 'TermFF'))]
            + [sig('Adaptation', 60, 2, lo=0, hi=2)])
        comments.append(f'CM_ BO_ {0x280 + k} "Control terms of node {k} (board mode), duty; '
                        'Adaptation: the adapted feedforward; bits 62..63 reserved, 0.";')
        vals.append(f'VAL_ {0x280 + k} Adaptation 0 "off" 1 "learning" 2 "frozen" ;')
        cycle.append((0x280 + k, 100))
        msgs.append([f'BO_ {0x80 + k} FAULT_N{k}: 8 {b}', sig('ActiveFaults', 0, 32),
                     sig('FaultCount', 32, 8)])
        comments.append(f'CM_ BO_ {0x80 + k} "Device faults of node {k}: sent on every change '
                        'and every 100 ms while any is set; bits 40..63 reserved, 0.";')
        msgs.append([f'BO_ {0x700 + k} HEARTBEAT_N{k}: 8 {b}', sig('State', 0, 8, lo=0, hi=4),
                     sig('FwVersion', 8, 8), sig('CmdLost', 16, 16),
                     sig('UptimeMs', 32, 32, unit='ms')])
        comments.append(f'CM_ BO_ {0x700 + k} "Heartbeat of node {k}.";')
        cycle.append((0x700 + k, 100))
        vals.append(f'VAL_ {0x700 + k} State ' + ' '.join(f'{v} "{n}"' for v, n in STATES)
                    + ' ;')
        msgs.append([f'BO_ {0x740 + k} IDENTITY_N{k}: 8 {b}', sig('Protocol', 0, 8),
                     sig('FwMajor', 8, 8), sig('FwMinor', 16, 8), sig('Conventions', 24, 8),
                     sig('Serial', 32, 32)])
        comments.append(f'CM_ BO_ {0x740 + k} "Identity of node {k}: at boot and on IDENTIFY; '
                        'Conventions bit 0 Hall angle grows on reel-in, bit 1 current positive '
                        'with positive duty, bit 2 positive duty reels in; v2 requires 7.";')
        msgs.append([f'BO_ {0x600 + k} CONFIG_N{k}: 8 DRIVER', sig('Key', 0, 8, rx=b),
                     f' SG_ Value : 32|32@1- (1,0) [-3.4E+038|3.4E+038] "" {b}'])
        comments.append(f'CM_ BO_ {0x600 + k} "Configuration write (or read: Key | 0x80) to '
                        f'node {k}; bits 8..31 reserved, 0.";')
        msgs.append([f'BO_ {0x580 + k} CONFIG_ACK_N{k}: 8 {b}', sig('Key', 0, 8),
                     sig('Result', 8, 8, lo=0, hi=3),
                     ' SG_ Value : 32|32@1- (1,0) [-3.4E+038|3.4E+038] "" DRIVER'])
        comments.append(f'CM_ BO_ {0x580 + k} "Answer of node {k} to a configuration write; '
                        'bits 16..31 reserved, 0.";')
        for mid in (0x600 + k, 0x580 + k):
            vals.append(f'VAL_ {mid} Key ' + ' '.join(f'{v} "{n}"' for v, n in KEYS) + ' ;')
            valtypes.append(f'SIG_VALTYPE_ {mid} Value : 1;')
        vals.append(f'VAL_ {0x580 + k} Result ' + ' '.join(f'{v} "{n}"' for v, n in RESULTS)
                    + ' ;')
    fd_ids = []
    fd_messages(msgs, comments, cycle, fd_ids)
    out = ['VERSION "tendon_actuator 2"', '', 'NS_ :', '\tNS_DESC_', '\tCM_', '\tBA_DEF_',
           '\tBA_', '\tVAL_', '\tBA_DEF_DEF_', '\tSIG_VALTYPE_', '', 'BS_:', '',
           f'BU_: DRIVER {boards}', '']
    for m in msgs:
        out += m + ['']
    out.append('')
    out.append('CM_ "Tendon actuator board protocol v2, CAN 1 Mbit/s, standard ids, Intel '
               'byte order; classic frames DLC 8, and the FD frames of an FD bus (VFrameFormat '
               'StandardCAN_FD, BRS, data at 5 Mbit/s by default). Ids are base + node id '
               '(1..63), group frames base + group; this file lists nodes 1..8. Reference: '
               'doc/can_protocol.md.";')
    out += comments
    formats = ['StandardCAN', 'ExtendedCAN', 'reserved', 'J1939PG'] + ['reserved'] * 10 + [
        'StandardCAN_FD', 'ExtendedCAN_FD']
    out += ['BA_DEF_  "BusType" STRING ;', 'BA_DEF_  "Baudrate" INT 1000 1000000;',
            'BA_DEF_ BO_  "GenMsgCycleTime" INT 0 65535;',
            'BA_DEF_ BO_  "VFrameFormat" ENUM ' + ','.join(f'"{f}"' for f in formats) + ';',
            'BA_DEF_ BO_  "CANFD_BRS" ENUM "0","1";',
            'BA_DEF_DEF_  "BusType" "CAN";',
            'BA_DEF_DEF_  "Baudrate" 1000000;', 'BA_DEF_DEF_  "GenMsgCycleTime" 0;',
            'BA_DEF_DEF_  "VFrameFormat" "StandardCAN";', 'BA_DEF_DEF_  "CANFD_BRS" "1";',
            'BA_ "BusType" "CAN";', 'BA_ "Baudrate" 1000000;']
    out += [f'BA_ "GenMsgCycleTime" BO_ {mid} {ms};' for mid, ms in cycle]
    out += [f'BA_ "VFrameFormat" BO_ {mid} {FD_FRAME};' for mid in fd_ids]
    out += vals + valtypes
    OUT.write_text('\n'.join(out) + '\n')
    print(f'wrote {OUT}')


if __name__ == '__main__':
    main()
