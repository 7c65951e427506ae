"""Graph invariants shared by the example-based and the property-based tests."""
from keypose_addon.core.graph import CLIP_EDGE


def assert_key_poses_mapped(g, db):
    """Every key pose lies on a kept clip edge that contains its frame, at
    the right offset, or is listed as lost -- and the list is exactly those."""
    assert len(g.key_pose_edge) == len(db.key_poses)
    for q, kp in enumerate(db.key_poses):
        e = g.key_pose_edge[q]
        if e < 0:
            assert q in g.lost_key_poses
            continue
        assert g.edge_kind[e] == CLIP_EDGE and g.edge_clip[e] == kp.clip
        assert g.edge_start[e] <= kp.row < g.edge_end[e]
        assert g.key_pose_offset[q] == kp.row - g.edge_start[e]
    assert g.lost_key_poses == [q for q in range(len(db.key_poses)) if g.key_pose_edge[q] < 0]
