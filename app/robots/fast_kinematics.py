"""The tool pose as one compiled kernel: translation and quaternion from `q` without Pinocchio on the hot path.

`Kinematics.tool_pose` + `pin.Quaternion` costs three Python-to-C++ crossings, an `SE3` copy and a quaternion
object per call; after the process idles between frames each of those runs from cold caches. `ToolPoseKernel`
reads the chain from the base to the tool frame out of the (possibly reduced) Pinocchio model once, packs it
into one flat float64 array, and `_tool_pose` (one numba call, GIL released) walks it.

The arithmetic mirrors Pinocchio's operation for operation: a revolute joint's placement times its rotation as
`TransformRevoluteTpl::se3Action` does it (two columns mixed by cos/sin, the third their cross product),
Rodrigues' formula for an unaligned axis (`toRotationMatrix`), `SE3 * SE3` with the summation order this Eigen
build uses for a 3x3 product and a 3x3 matrix times a vector (rows 0 and 1 summed left to right, row 2 as
`a0 + (a1 + a2)`: two rows go as one SIMD packet, the last one alone), and Eigen's rotation-matrix-to-quaternion
(trace > 0 branch, else the largest diagonal entry `i` with `j, k` cyclic after it; the trace summed as
`m00 + (m11 + m22)`). With the Pinocchio wheel this project installs the results are bit-identical to
`Kinematics.tool_pose` + `pin.Quaternion`. The contract (and the tests) is 1e-12 and the same quaternion sign;
mirroring the order is what keeps the sign where the rotation sits on a branch boundary of the conversion
(trace 0, equal diagonal entries: joints at multiples of pi/2), where any rounding difference would flip it.

Layout of `ToolPoseKernel.params` (float64, flat): `[n, nq]`, then per joint of the chain, base first, a block
of `JOINT_BLOCK` values `[kind, idx_q, R (9, row-major), p (3), axis (3)]` (the joint's placement in its parent
joint's frame, and its unit axis), then the tool frame's placement in the last joint's frame `[R (9), p (3)]`.
`kind`: 0, 1, 2 for a revolute joint about x, y, z; 3 for an unaligned axis; plus 4 for the unbounded variants
(configuration `(cos, sin)` at `idx_q`, `idx_q + 1`).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from app.core.jit import kernel
from app.robots.kinematics import Kinematics

JOINT_BLOCK = 17  # kind, idx_q, rotation (9), translation (3), axis (3)
_HEADER = 2  # n, nq

#: Pinocchio joint type -> (kind, axis)
_ALIGNED = {
    "JointModelRX": (0, (1.0, 0.0, 0.0)), "JointModelRY": (1, (0.0, 1.0, 0.0)), "JointModelRZ": (2, (0.0, 0.0, 1.0)),
    "JointModelRUBX": (4, (1.0, 0.0, 0.0)), "JointModelRUBY": (5, (0.0, 1.0, 0.0)),
    "JointModelRUBZ": (6, (0.0, 0.0, 1.0)),
}
_UNALIGNED = {"JointModelRevoluteUnaligned": 3, "JointModelRevoluteUnboundedUnaligned": 7}


@kernel("void(float64[::1], float64[::1], float64[::1])")
def _tool_pose(params: np.ndarray, q: np.ndarray, out: np.ndarray) -> None:
    """Writes the tool pose `[x, y, z, qw, qx, qy, qz]` (m, base frame) into `out[:7]`; layout in the module doc."""
    n = int(params[0])
    if q.shape[0] != int(params[1]):
        raise ValueError("q has the wrong length for this kinematic chain")
    if out.shape[0] < 7:
        raise ValueError("out must hold 7 values")
    # the running pose of the current joint in the base frame (rotation row-major r.., translation t.)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    t0 = t1 = t2 = 0.0
    for i in range(n + 1):
        b = _HEADER + JOINT_BLOCK * i
        if i == n:  # the tool frame's fixed placement on the last joint
            m00, m01, m02 = params[b], params[b + 1], params[b + 2]
            m10, m11, m12 = params[b + 3], params[b + 4], params[b + 5]
            m20, m21, m22 = params[b + 6], params[b + 7], params[b + 8]
            l0, l1, l2 = params[b + 9], params[b + 10], params[b + 11]
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = m00, m01, m02, m10, m11, m12, m20, m21, m22
        else:
            kind = int(params[b])
            k = int(params[b + 1])
            if kind >= 4:  # unbounded: the configuration is (cos, sin)
                c = q[k]
                s = q[k + 1]
                kind -= 4
            else:
                s = math.sin(q[k])
                c = math.cos(q[k])
            m00, m01, m02 = params[b + 2], params[b + 3], params[b + 4]
            m10, m11, m12 = params[b + 5], params[b + 6], params[b + 7]
            m20, m21, m22 = params[b + 8], params[b + 9], params[b + 10]
            l0, l1, l2 = params[b + 11], params[b + 12], params[b + 13]
            # a = placement rotation * joint rotation
            if kind == 0:
                a00, a10, a20 = m00, m10, m20
                a01, a11, a21 = c * m01 + s * m02, c * m11 + s * m12, c * m21 + s * m22
                a02 = a10 * a21 - a20 * a11
                a12 = a20 * a01 - a00 * a21
                a22 = a00 * a11 - a10 * a01
            elif kind == 1:
                a02, a12, a22 = c * m02 + s * m00, c * m12 + s * m10, c * m22 + s * m20
                a01, a11, a21 = m01, m11, m21
                a00 = a11 * a22 - a21 * a12
                a10 = a21 * a02 - a01 * a22
                a20 = a01 * a12 - a11 * a02
            elif kind == 2:
                a00, a10, a20 = c * m00 + s * m01, c * m10 + s * m11, c * m20 + s * m21
                a02, a12, a22 = m02, m12, m22
                a01 = a12 * a20 - a22 * a10
                a11 = a22 * a00 - a02 * a20
                a21 = a02 * a10 - a12 * a00
            else:  # Rodrigues, as Pinocchio's toRotationMatrix, then placement * joint as SE3 * SE3
                x, y, z = params[b + 14], params[b + 15], params[b + 16]
                sx, sy, sz = s * x, s * y, s * z
                one_c = 1.0 - c
                cx, cy, cz = one_c * x, one_c * y, one_c * z
                j01 = cx * y - sz
                j10 = cx * y + sz
                j02 = cx * z + sy
                j20 = cx * z - sy
                j12 = cy * z - sx
                j21 = cy * z + sx
                j00, j11, j22 = cx * x + c, cy * y + c, cz * z + c
                a00 = (m00 * j00 + m01 * j10) + m02 * j20
                a01 = (m00 * j01 + m01 * j11) + m02 * j21
                a02 = (m00 * j02 + m01 * j12) + m02 * j22
                a10 = (m10 * j00 + m11 * j10) + m12 * j20
                a11 = (m10 * j01 + m11 * j11) + m12 * j21
                a12 = (m10 * j02 + m11 * j12) + m12 * j22
                a20 = m20 * j00 + (m21 * j10 + m22 * j20)
                a21 = m20 * j01 + (m21 * j11 + m22 * j21)
                a22 = m20 * j02 + (m21 * j12 + m22 * j22)
        if i == 0 and n > 0:  # Pinocchio: the first joint's pose is its local pose (no product with identity)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = a00, a01, a02, a10, a11, a12, a20, a21, a22
            t0, t1, t2 = l0, l1, l2
            continue
        # (r, t) * (a, l) = (r a, t + r l), each sum in Eigen's order (see the module doc)
        t0 = t0 + ((r00 * l0 + r01 * l1) + r02 * l2)
        t1 = t1 + ((r10 * l0 + r11 * l1) + r12 * l2)
        t2 = t2 + (r20 * l0 + (r21 * l1 + r22 * l2))
        n00 = (r00 * a00 + r01 * a10) + r02 * a20
        n01 = (r00 * a01 + r01 * a11) + r02 * a21
        n02 = (r00 * a02 + r01 * a12) + r02 * a22
        n10 = (r10 * a00 + r11 * a10) + r12 * a20
        n11 = (r10 * a01 + r11 * a11) + r12 * a21
        n12 = (r10 * a02 + r11 * a12) + r12 * a22
        n20 = r20 * a00 + (r21 * a10 + r22 * a20)
        n21 = r20 * a01 + (r21 * a11 + r22 * a21)
        n22 = r20 * a02 + (r21 * a12 + r22 * a22)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = n00, n01, n02, n10, n11, n12, n20, n21, n22
    out[0] = t0
    out[1] = t1
    out[2] = t2
    # Eigen's Quaternion(Matrix3): the trace branch, else the largest diagonal entry i with j, k cyclic after it
    tr = r00 + (r11 + r22)
    if tr > 0.0:
        h = math.sqrt(tr + 1.0)
        w = 0.5 * h
        h = 0.5 / h
        qx = (r21 - r12) * h
        qy = (r02 - r20) * h
        qz = (r10 - r01) * h
    else:
        i = 0
        if r11 > r00:
            i = 1
        if (i == 0 and r22 > r00) or (i == 1 and r22 > r11):
            i = 2
        if i == 0:
            h = math.sqrt(r00 - r11 - r22 + 1.0)
            qx = 0.5 * h
            h = 0.5 / h
            w = (r21 - r12) * h
            qy = (r10 + r01) * h
            qz = (r20 + r02) * h
        elif i == 1:
            h = math.sqrt(r11 - r22 - r00 + 1.0)
            qy = 0.5 * h
            h = 0.5 / h
            w = (r02 - r20) * h
            qz = (r21 + r12) * h
            qx = (r01 + r10) * h
        else:
            h = math.sqrt(r22 - r00 - r11 + 1.0)
            qz = 0.5 * h
            h = 0.5 / h
            w = (r10 - r01) * h
            qx = (r02 + r20) * h
            qy = (r12 + r21) * h
    out[3] = w
    out[4] = qx
    out[5] = qy
    out[6] = qz


def pack_chain(model: pin.Model, frame_id: int) -> np.ndarray:
    """The flat parameter array of `_tool_pose` for frame `frame_id` of `model` (layout in the module doc).

    Raises `ValueError` for a joint on the chain that is not a revolute one (prismatic, spherical, free-flyer,
    composite, mimic...): the kernel has no arithmetic for it.
    """
    frame = model.frames[frame_id]
    joint = int(frame.parentJoint if hasattr(frame, "parentJoint") else frame.parent)
    chain: list[int] = []
    while joint > 0:
        chain.append(joint)
        joint = int(model.parents[joint])
    chain.reverse()
    params = np.zeros(_HEADER + JOINT_BLOCK * len(chain) + 12)
    params[0], params[1] = len(chain), model.nq
    for i, jid in enumerate(chain):
        jm = model.joints[jid]
        kind_name = jm.shortname()
        if kind_name in _ALIGNED:
            kind, axis = _ALIGNED[kind_name]
        elif kind_name in _UNALIGNED:
            # the motion subspace's angular part is the axis (the bindings expose no `axis` on the unbounded one)
            kind, axis = _UNALIGNED[kind_name], tuple(float(a) for a in np.asarray(jm.createData().S).reshape(6)[3:])
        else:
            raise ValueError(f"joint {model.names[jid]!r} is a {kind_name}; the compiled tool pose handles revolute "
                             f"joints only ({', '.join(sorted((*_ALIGNED, *_UNALIGNED)))})")
        placement = model.jointPlacements[jid]
        b = _HEADER + JOINT_BLOCK * i
        params[b], params[b + 1] = kind, jm.idx_q
        params[b + 2:b + 11] = placement.rotation.reshape(9)  # row-major
        params[b + 11:b + 14] = placement.translation
        params[b + 14:b + 17] = axis
    b = _HEADER + JOINT_BLOCK * len(chain)
    params[b:b + 9] = frame.placement.rotation.reshape(9)
    params[b + 9:b + 12] = frame.placement.translation
    return params


class ToolPoseKernel:
    """The tool pose of one `Kinematics` as a compiled call. Stateless after construction: thread-safe."""

    def __init__(self, kin: Kinematics) -> None:
        self.dof = kin.desc.dof
        self.params = pack_chain(kin.model, kin.tool_id)

    def pose_into(self, q: np.ndarray, out: np.ndarray) -> None:
        """`out[:7] = [x, y, z, qw, qx, qy, qz]`: the tool in the base frame (m), the quaternion as
        `pin.Quaternion` gives it. `q` and `out`: contiguous float64, `q` of shape (dof,)."""
        _tool_pose(self.params, q, out)

    def pose(self, q: np.ndarray) -> np.ndarray:
        """The tool pose `[x, y, z, qw, qx, qy, qz]` for any array-like `q` (a new array)."""
        out = np.empty(7)
        _tool_pose(self.params, np.ascontiguousarray(q, dtype=np.float64), out)
        return out
