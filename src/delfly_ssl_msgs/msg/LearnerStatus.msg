# Published by the learner at 1 Hz (transient local).
std_msgs/Header header
string learner
string dictionary_id
uint32 training_samples
uint32 capacity
uint32 near_collisions
uint32 labelled_total
float32 correlation        # running Pearson r vs ground truth; NaN without ground truth
float32 correlation_window # seconds
uint32 rejected_near_collisions  # refused by the trigger check: no approach before them, or
                                 # the trained learner confidently saw the obstacle far away
