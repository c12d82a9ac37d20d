"""fingertip_detector: the receiver's fingertips around the object, and the grasp rule.

Built so far (issue 5 continues): the vision grasp rule of LAB.md §6 (:mod:`.grasp_rule`)
and Pascal VOC annotations as labelImg writes them (:mod:`.voc`). The SSD detector, its
dataset and the streaming service are still to come, so ``handover fingertip_detector``
does not run yet.
"""
