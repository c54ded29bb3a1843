"""A subscription that tells which publisher sent each message: rcl's take, with its GID.

Jazzy's rclpy hands a callback the sample's source and receive timestamps and the
publication sequence number, but not the publisher's GID (rclpy added
``MessageInfo.publisher_gid`` in 2025, after Jazzy), and a sequence number without its
publisher says nothing when two publishers share a topic. `InfoSubscription` is a
rclpy `Waitable` around a subscription of rclpy's own making that takes each sample with
``rcl_take_serialized_message`` (through ctypes, from the rcl library rclpy has already
loaded), so the whole ``rmw_message_info_t`` comes with it, GID included; the message is
deserialized by rclpy. It has no QoS event handlers, so nothing is logged when a
publisher's QoS is incompatible with it (the intake's two subscriptions of a topic take
every publisher between them; see `command_intake`).
"""

from __future__ import annotations

import ctypes
import threading
from typing import Any, Callable, Dict, Optional, Tuple

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.serialization import deserialize_message
from rclpy.type_support import check_is_valid_msg_type
from rclpy.waitable import NumberOfEntities, Waitable

_RCL_RET_OK = 0
_GID_SIZE = 16  # RMW_GID_STORAGE_SIZE since Iron
_NO_SEQUENCE = (0, 2 ** 64 - 1)  # unset, RMW_MESSAGE_INFO_SEQUENCE_NUMBER_UNSUPPORTED


class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p),
                ('reallocate', ctypes.c_void_p), ('zero_allocate', ctypes.c_void_p),
                ('state', ctypes.c_void_p)]


class _Bytes(ctypes.Structure):  # rcutils_uint8_array_t, rmw_serialized_message_t
    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


class _Gid(ctypes.Structure):
    _fields_ = [('implementation_identifier', ctypes.c_char_p),
                ('data', ctypes.c_uint8 * _GID_SIZE)]


class _MessageInfo(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64),
                ('reception_sequence_number', ctypes.c_uint64),
                ('publisher_gid', _Gid), ('from_intra_process', ctypes.c_bool),
                ('_spare', ctypes.c_uint8 * 64)]  # room, should a later rmw add a field


class _Rcl:
    """The two C functions used, loaded once."""

    def __init__(self) -> None:
        rcutils = ctypes.CDLL('librcutils.so')
        rcl = ctypes.CDLL('librcl.so')
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [
            ctypes.POINTER(_Bytes), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Bytes)]
        rcl.rcl_take_serialized_message.argtypes = [
            ctypes.c_void_p, ctypes.POINTER(_Bytes), ctypes.POINTER(_MessageInfo),
            ctypes.c_void_p]
        self.rcutils, self.rcl = rcutils, rcl


_lib: Optional[_Rcl] = None


def available() -> bool:
    """True if rcl's take can be reached here (it is wherever rclpy runs on librcl)."""
    global _lib
    if _lib is None:
        try:
            _lib = _Rcl()
        except (OSError, AttributeError):
            return False
    return True


#: What the callback is given besides the message: the sample's info, as rclpy's
#: MessageInfo dict, with 'publisher_gid' (bytes) added.
InfoCallback = Callable[[Any, Dict[str, Any]], None]


class InfoSubscription(Waitable):
    """A subscription whose callback gets `(msg, info)`, info with the publisher's GID.

    Add it with ``node.add_waitable``; `destroy` it (after ``node.remove_waitable``)
    before its node goes.
    """

    def __init__(self, node, msg_type, topic: str, qos, callback: InfoCallback) -> None:
        super().__init__(node.default_callback_group)
        check_is_valid_msg_type(msg_type)
        if not available():
            raise RuntimeError('rcl_take_serialized_message cannot be reached here')
        self._lib = _lib
        self.msg_type = msg_type
        self.callback = callback
        with node.handle:
            self._handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                               qos.get_c_qos_profile())
        self._index: Optional[int] = None
        self._ready = False
        # The buffer is freed by destroy(), perhaps while a thread that did not stop in
        # time still takes: the take and the freeing are each done under the lock.
        self._lock = threading.Lock()
        self._destroyed = False
        self._info = _MessageInfo()
        self._bytes = _Bytes()
        allocator = self._lib.rcutils.rcutils_get_default_allocator()
        if self._lib.rcutils.rcutils_uint8_array_init(ctypes.byref(self._bytes), 256,
                                                      ctypes.byref(allocator)) != 0:
            raise MemoryError('no buffer for a serialized message')

    # Waitable
    def __enter__(self):
        self._handle.__enter__()

    def __exit__(self, t, v, tb):
        self._handle.__exit__(t, v, tb)

    def get_num_entities(self) -> NumberOfEntities:
        return NumberOfEntities(num_subs=1)

    def add_to_wait_set(self, wait_set) -> None:
        self._index = wait_set.add_subscription(self._handle)

    def is_ready(self, wait_set) -> bool:
        if self._index is not None and wait_set.is_ready('subscription', self._index):
            self._ready = True
        return self._ready

    def take_data(self) -> Optional[Tuple[Any, Dict[str, Any]]]:
        if not self._ready:
            return None
        self._ready = False
        info = self._info
        with self._lock:
            if self._destroyed:
                return None
            with self._handle:
                ret = self._lib.rcl.rcl_take_serialized_message(
                    self._handle.pointer, ctypes.byref(self._bytes), ctypes.byref(info),
                    None)
            if ret != _RCL_RET_OK:  # taken by nobody else: nothing there after all
                return None
            raw = ctypes.string_at(self._bytes.buffer, self._bytes.buffer_length)
        seq = info.publication_sequence_number
        return deserialize_message(raw, self.msg_type), {
            'source_timestamp': info.source_timestamp,
            'received_timestamp': info.received_timestamp,
            'publication_sequence_number': None if seq in _NO_SEQUENCE else seq,
            'publisher_gid': bytes(info.publisher_gid.data)}

    async def execute(self, taken) -> None:
        if taken is not None:
            self.callback(*taken)

    def destroy(self) -> None:
        """Release the subscription (once no wait uses it) and the buffer."""
        with self._lock:
            if self._destroyed:
                return
            self._destroyed = True
            self._handle.destroy_when_not_in_use()
            self._lib.rcutils.rcutils_uint8_array_fini(ctypes.byref(self._bytes))


__all__ = ['InfoCallback', 'InfoSubscription', 'available']
