"""HTTP status / gRPC code -> typed error, with the server's message kept."""

import pytest

from taskanchor_client import errors

HTTP_CASES = [
    (400, "bad_request", errors.BadRequest),
    (401, "unauthenticated", errors.Unauthenticated),
    (403, "forbidden", errors.Forbidden),
    (404, "session_not_found", errors.SessionNotFound),
    (409, "step_conflict", errors.StepConflict),
    (413, "too_large", errors.RequestTooLarge),
    (415, "unsupported_media_type", errors.BadRequest),
    (422, "invalid_observation", errors.InvalidObservation),
    (503, "not_ready", errors.ServerNotReady),
    (500, "internal", errors.PolicyServerError),
]


@pytest.mark.parametrize(("status", "code", "cls"), HTTP_CASES)
def test_error_from_http(status, code, cls):
    body = {"error": {"code": code, "message": f"the server says {status}"}}
    error = errors.error_from_http(status, body)
    assert type(error) is cls
    assert (error.status, error.code, error.message) == (status, code, f"the server says {status}")
    assert error.grpc_code is None
    assert f"the server says {status}" in str(error)


def test_http_without_protocol_body():
    error = errors.error_from_http(502, "<html>Bad Gateway</html>")
    assert type(error) is errors.PolicyServerError
    assert error.message == "HTTP 502: <html>Bad Gateway</html>" and error.code == "error"
    assert errors.error_from_http(404, None).code == "session_not_found"  # the class default


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ({"error": {"code": "step_conflict", "message": "out of order", "expected_step": 7}}, 7),
        ({"error": {"code": "step_conflict", "message": "out of order"}, "expected_step": 4}, 4),
        ({"error": {"code": "step_conflict", "message": "step 9 refused: expected step 3"}}, 3),
        ({"error": {"code": "step_conflict", "message": "observation differs from step 2"}}, None),
    ],
)
def test_step_conflict_expected_step(body, expected):
    error = errors.error_from_http(409, body)
    assert isinstance(error, errors.StepConflict)
    assert error.expected_step == expected


@pytest.mark.parametrize(
    ("message", "expected"),
    [
        ("step 5 is out of order; expected step 2", 2),
        ("expected_step=11", 11),
        ("the server expects step 0", 0),
        ("Expected next step: 8", 8),
        ("no number here", None),
    ],
)
def test_expected_step_from_message(message, expected):
    assert errors.expected_step_from(message) == expected


GRPC_CASES = [
    ("INVALID_ARGUMENT", errors.InvalidObservation, 422),
    ("UNAUTHENTICATED", errors.Unauthenticated, 401),
    ("PERMISSION_DENIED", errors.Forbidden, 403),
    ("NOT_FOUND", errors.SessionNotFound, 404),
    ("FAILED_PRECONDITION", errors.StepConflict, 409),
    ("RESOURCE_EXHAUSTED", errors.RequestTooLarge, 413),
    ("UNAVAILABLE", errors.ServerNotReady, 503),
    ("INTERNAL", errors.PolicyServerError, None),
]


@pytest.mark.parametrize(("name", "cls", "status"), GRPC_CASES)
def test_error_from_grpc(name, cls, status):
    import grpc

    error = errors.error_from_grpc(getattr(grpc.StatusCode, name), "the server's words")
    assert type(error) is cls
    assert (error.grpc_code, error.status, error.message) == (name, status, "the server's words")
    # the code's name works as well (errors.py itself never imports grpc)
    assert type(errors.error_from_grpc(name, "x")) is cls


def test_grpc_step_conflict_parses_expected_step():
    error = errors.error_from_grpc("FAILED_PRECONDITION", "got step 4, expected step 3")
    assert isinstance(error, errors.StepConflict) and error.expected_step == 3


@pytest.mark.parametrize(
    ("name", "details", "connected"),
    [
        ("DEADLINE_EXCEEDED", "Deadline Exceeded", True),
        ("CANCELLED", "Locally cancelled", True),
        ("UNAVAILABLE", "failed to connect to all addresses; last error: ...", False),
        ("UNAVAILABLE", "Socket closed", True),
        ("UNAVAILABLE", "recvmsg:Connection reset by peer", True),
    ],
)
def test_grpc_transport_failures(name, details, connected):
    error = errors.error_from_grpc(name, details)
    assert type(error) is errors.TransportError
    assert error.retryable and error.connected is connected and error.status is None


def test_retryable_classes():
    assert errors.ServerNotReady("x").retryable and errors.TransportError("x").retryable
    for cls in (errors.SessionNotFound, errors.StepConflict, errors.InvalidObservation):
        assert not cls("x").retryable


def test_parse_reply_wraps_malformed_replies():
    def parse(reply):
        return reply["field"]

    assert errors.parse_reply(parse, {"field": 1}, "thing") == 1
    with pytest.raises(errors.BadReply, match="unreadable thing reply"):
        errors.parse_reply(parse, {}, "thing")
