"""A local HTTP server that speaks enough of the Anthropic Messages API and the OpenAI chat
completions API to run the real SDKs against scripted answers."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


@dataclass
class Scripted:
    status: int = 200
    body: Any = None
    delay_s: float = 0.0
    headers: dict[str, str] = field(default_factory=dict)


def anthropic_tool(plan: dict[str, Any], model: str = "claude-sonnet-4-5") -> Scripted:
    return anthropic_content(
        [{"type": "tool_use", "id": "toolu_1", "name": "submit_plan", "input": plan}], model
    )


def anthropic_text(text: str) -> Scripted:
    return anthropic_content([{"type": "text", "text": text}])


def anthropic_content(content: list[dict[str, Any]], model: str = "claude-sonnet-4-5") -> Scripted:
    return Scripted(
        body={
            "id": "msg_1",
            "type": "message",
            "role": "assistant",
            "model": model,
            "content": content,
            "stop_reason": "tool_use",
            "stop_sequence": None,
            "usage": {"input_tokens": 120, "output_tokens": 40},
        }
    )


def anthropic_error(status: int, kind: str) -> Scripted:
    return Scripted(
        status,
        {"type": "error", "error": {"type": kind, "message": f"scripted {kind}"}},
        headers={"retry-after-ms": "10"},
    )


def openai_text(text: str, model: str = "gpt-4o") -> Scripted:
    return Scripted(
        body={
            "id": "chatcmpl-1",
            "object": "chat.completion",
            "created": 0,
            "model": model,
            "choices": [
                {"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}
            ],
            "usage": {"prompt_tokens": 90, "completion_tokens": 30, "total_tokens": 120},
        }
    )


def openai_error(status: int) -> Scripted:
    return Scripted(
        status, {"error": {"message": "scripted", "type": "rate_limit"}}, headers={"retry-after-ms": "10"}
    )


class LlmServer:
    """Answers POSTs with the scripted answers in order; keeps every request it saw."""

    def __init__(self, script: list[Scripted]) -> None:
        self.script = list(script)
        self.requests: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                length = int(self.headers.get("content-length", 0))
                body = json.loads(self.rfile.read(length) or b"{}")
                with server._lock:
                    server.requests.append(
                        {
                            "path": self.path,
                            "headers": {k.lower(): v for k, v in self.headers.items()},
                            "body": body,
                        }
                    )
                    answer = (
                        server.script.pop(0) if server.script else Scripted(500, {"error": "script ran out"})
                    )
                time.sleep(answer.delay_s)
                data = json.dumps(answer.body).encode()
                try:
                    self.send_response(answer.status)
                    self.send_header("content-type", "application/json")
                    self.send_header("content-length", str(len(data)))
                    for name, value in answer.headers.items():
                        self.send_header(name, value)
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up waiting, as a timeout test wants

            def log_message(self, *args: object) -> None:
                pass

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._httpd.server_address[1]}"
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)

    def __enter__(self) -> LlmServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
