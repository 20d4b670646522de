"""The controller as a service: ``hrqp serve`` (docs/service.md).

The loop (:mod:`hrqp.service.servo`), the network side (:mod:`hrqp.service.server`), the
protocol (:mod:`hrqp.service.protocol`) and the clients (:mod:`hrqp.service.client`). Sits on
top of the core: nothing in the control path imports it.
"""

from hrqp.service.client import AsyncClient, Client, ServiceError
from hrqp.service.protocol import PROTOCOL_VERSION, ErrorCode, ServoCode
from hrqp.service.server import Service, ServiceConfig
from hrqp.service.servo import ServoConfig, ServoCore

__all__ = [
    "PROTOCOL_VERSION",
    "AsyncClient",
    "Client",
    "ErrorCode",
    "Service",
    "ServiceConfig",
    "ServiceError",
    "ServoCode",
    "ServoConfig",
    "ServoCore",
]
