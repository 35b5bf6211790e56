"""An independent EtherCAT master (SOEM, through pysoem) against cdhrm's emulated drives.

Usage: soem_conformance.py IFACE CABLE SPEED_MILLI_RPM
Finds and identifies every drive (SII), maps its process data over CoE (its own
mapping, not cdhrm's master's), configures distributed clocks, brings the bus to OP,
enables every drive through CiA 402 and runs drive CABLE (from 1) at the given target
velocity for 300 cycles. Prints one JSON object of what it saw.
"""
import json
import struct
import sys
import time

import pysoem

iface, cable, speed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
m = pysoem.Master()
m.open(iface)
found = m.config_init()
report = {"found": found, "slaves": []}
for s in m.slaves:
    report["slaves"].append({"name": s.name, "vendor": s.man, "product": s.id, "revision": s.rev})


def setup(pos):
    s = m.slaves[pos]
    s.sdo_write(0x1C12, 0, bytes([0]))
    s.sdo_write(0x1C13, 0, bytes([0]))
    # Outputs: controlword, target velocity. Inputs: statusword, position, velocity.
    for pdo, entries in ((0x1601, [0x60400010, 0x60FF0020]), (0x1A01, [0x60410010, 0x60640020, 0x606C0020])):
        s.sdo_write(pdo, 0, bytes([0]))
        for k, e in enumerate(entries):
            s.sdo_write(pdo, k + 1, struct.pack("<I", e))
        s.sdo_write(pdo, 0, bytes([len(entries)]))
    s.sdo_write(0x1C12, 1, struct.pack("<H", 0x1601))
    s.sdo_write(0x1C12, 0, bytes([1]))
    s.sdo_write(0x1C13, 1, struct.pack("<H", 0x1A01))
    s.sdo_write(0x1C13, 0, bytes([1]))
    s.sdo_write(0x6060, 0, bytes([9]))
    s.sdo_write(0x60A9, 0, struct.pack("<I", 0xFDB44700))
    # The SM watchdog at 1 s: this script's cycle is Python's, on a loaded test machine.
    s.set_watchdog("processdata", 1000)


for s in m.slaves:
    s.config_func = setup
report["iomap_bytes"] = m.config_map()
report["image"] = [len(m.slaves[0].output), len(m.slaves[0].input)]
report["dc"] = bool(m.config_dc())
report["safe_op"] = m.state_check(pysoem.SAFEOP_STATE, 50000) == pysoem.SAFEOP_STATE
# An SDO read of the identity, beside the SII's.
report["sdo_vendor"] = struct.unpack("<I", m.slaves[0].sdo_read(0x1018, 1))[0]
m.state = pysoem.OP_STATE
m.write_state()
for _ in range(200):
    m.send_processdata()
    m.receive_processdata(100000)
    if m.state_check(pysoem.OP_STATE, 1000) == pysoem.OP_STATE:
        break
report["op"] = m.read_state() == pysoem.OP_STATE
report["expected_wkc"] = m.expected_wkc


def cycle(words, target):
    for k, s in enumerate(m.slaves):
        s.output = struct.pack("<Hi", words, target if k == cable - 1 else 0)
    m.send_processdata()
    wkc = m.receive_processdata(100000)
    time.sleep(0.001)
    return wkc


wkcs = []
for word in (0x06, 0x07, 0x0F):
    for _ in range(3):
        wkcs.append(cycle(word, 0))
report["statuswords"] = [struct.unpack("<Hii", s.input)[0] for s in m.slaves]
start = struct.unpack("<Hii", m.slaves[cable - 1].input)[1]
for _ in range(300):
    wkcs.append(cycle(0x0F, speed))
for _ in range(30):
    wkcs.append(cycle(0x0F, 0))
status, end, velocity = struct.unpack("<Hii", m.slaves[cable - 1].input)
report["moved_counts"] = end - start
report["others_moved"] = max(abs(struct.unpack("<Hii", s.input)[1]) for k, s in enumerate(m.slaves) if k != cable - 1)
report["wkc_min"], report["wkc_max"] = min(wkcs), max(wkcs)
for _ in range(3):
    cycle(0x00, 0)
m.state = pysoem.INIT_STATE
m.write_state()
m.close()
print(json.dumps(report))
