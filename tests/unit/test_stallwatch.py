"""digest(): one line per busy thread of a gdb dump; idle Tokio workers are left out."""

from __future__ import annotations

from zenav.deploy.stallwatch import digest

SO = "from /venv/lib/python3.11/site-packages/zenoh/zenoh.abi3.so"
DUMP = f'''[New LWP 27692]
Thread 3 (Thread 0x7fd3b95fa6c0 (LWP 27692) "rx-0"):
#0  0x00007fd3c3d26f36 in epoll_wait (epfd=18, events=0x7fd3ac030510, maxevents=1024, timeout=48) at ../sysdeps/unix/sysv/linux/epoll_wait.c:30
#1  0x00007fd3bb511ebc in <mio[2426032cd3efaa7b]::poll::Poll>::poll () {SO}
#2  0x00007fd3bb50df3a in <tokio[2025833d3f913330]::runtime::io::driver::Driver>::turn () {SO}

Thread 2 (Thread 0x7fd3b8df66c0 (LWP 27978) "net-2"):
#0  syscall () at ../sysdeps/unix/sysv/linux/x86_64/syscall.S:38
#1  0x00007fd3bb54773b in <std[1e3c4ec04c5261a9]::sys::sync::condvar::futex::Condvar>::wait_optional_timeout () {SO}
#2  0x00007fd3bb4ef31e in <tokio[2025833d3f913330]::runtime::blocking::pool::Inner>::run () {SO}

Thread 1 (Thread 0x7fd3b95fa6c1 (LWP 27693) "rx-1"):
#0  syscall () at ../sysdeps/unix/sysv/linux/x86_64/syscall.S:38
#1  0x00007fd3bb54773b in <std[1e3c4ec04c5261a9]::sys::sync::condvar::futex::Condvar>::wait_optional_timeout () {SO}
#2  0x00007fd3bb600000 in <zenoh_transport[aaaaaaaaaaaaaaaa]::common::pipeline::TransmissionPipelineProducer>::push_network_message () {SO}
#3  0x00007fd3bb600100 in zenoh_transport[aaaaaaaaaaaaaaaa]::unicast::universal::tx::<impl zenoh_transport::unicast::universal::transport::TransportUnicastUniversal>::internal_schedule () {SO}
#4  0x00007fd3bb600200 in zenoh[bbbbbbbbbbbbbbbb]::net::routing::dispatcher::pubsub::route_data () {SO}
#5  0x00007fd3bb600300 in <zenoh[bbbbbbbbbbbbbbbb]::net::routing::dispatcher::face::Face>::send_push () {SO}
'''


def test_only_the_busy_thread_is_told_with_its_frames_named_without_hashes_or_generics():
    lines = digest(DUMP)
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("rx-1: ")
    frames = line.removeprefix("rx-1: ").split(" <- ")
    assert len(frames) == 4                                  # the telling frames, innermost first
    assert frames[0] == "Condvar::wait_optional_timeout"
    assert frames[1] == "TransmissionPipelineProducer::push_network_message"
    assert frames[2] == "zenoh_transport::unicast::universal::tx::internal_schedule"
    assert frames[3] == "zenoh::net::routing::dispatcher::pubsub::route_data"


def test_an_empty_or_idle_dump_has_nothing_to_say():
    assert digest("") == []
    idle = DUMP.split("Thread 1 (")[0]
    assert digest(idle) == []


def test_a_thread_blocked_in_a_socket_close_is_named_by_the_call():
    dump = f'''Thread 9 (Thread 0x7f307dbf96c0 (LWP 5060) "rx-1"):
#0  0x00007f3088316a1a in __GI___close (fd=13) at ../sysdeps/unix/sysv/linux/close.c:27
#1  0x00007f307f5fb9dd in core[37f591cfbe66b0b1]::ptr::drop_glue::<zenoh_link_tcp[6e3e95430cee042f]::unicast::LinkUnicastTcp> () {SO}
#2  0x00007f307f38b472 in <zenoh_transport[c9982c04f4557434]::unicast::universal::link::TransportLinkUnicastUniversal>::start_rx::{{closure#0}}::{{closure#0}} () {SO}
'''
    (line,) = digest(dump)
    assert line.startswith("rx-1: __GI___close <- core::ptr::drop_glue <- TransportLinkUnicastUniversal::start_rx")
