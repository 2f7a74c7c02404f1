import pytest

from companion.cli import UsageError
from px4_bridge.transport import (
    Endpoint,
    SerialTransport,
    TcpTransport,
    UdpTransport,
    open_transport,
    parse_url,
)


@pytest.mark.parametrize(
    "url, endpoint",
    [
        ("udp://14541@127.0.0.1:14540", Endpoint("udp", "127.0.0.1", 14540, local_port=14541)),
        ("udpin://0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpout://10.41.1.1:14580", Endpoint("udpout", "10.41.1.1", 14580)),
        ("tcp://localhost:5760", Endpoint("tcp", "localhost", 5760)),
        ("serial:///dev/ttyAMA0:921600", Endpoint("serial", device="/dev/ttyAMA0", baud=921600)),
    ],
)
def test_parse_url(url, endpoint):
    assert parse_url(url) == endpoint


@pytest.mark.parametrize(
    "url, words",
    [
        ("127.0.0.1:14540", "no scheme"),
        ("udp://127.0.0.1:14540", "LOCAL_PORT@HOST:PORT"),
        ("udp://abc@127.0.0.1:14540", "local port 'abc'"),
        ("udpin://0.0.0.0:99999", "port '99999'"),
        ("udpout://:14540", "HOST:PORT"),
        ("tcp://host", "HOST:PORT"),
        ("serial://ttyS0:57600", "serial:///dev/ttyX:BAUD"),
        ("serial:///dev/ttyS0:12345", "baud 12345 is not supported"),
        ("http://x:1", "unknown scheme 'http'"),
    ],
)
def test_bad_urls_are_usage_errors_naming_the_url(url, words):
    with pytest.raises(UsageError) as err:
        parse_url(url)
    assert repr(url) in str(err.value) and words in str(err.value)


def test_open_transport_picks_the_class():
    assert isinstance(open_transport("udpin://127.0.0.1:1"), UdpTransport)
    assert open_transport("udp://2@127.0.0.1:1").datagrams
    tcp = open_transport("tcp://127.0.0.1:1")
    assert isinstance(tcp, TcpTransport) and not tcp.datagrams
    assert isinstance(open_transport("serial:///dev/null:57600"), SerialTransport)
