/* Look-ups on a profile's message table (portable C99). */
#include <string.h>

#include "profile.h"

int profile_find(const struct profile *p, uint32_t id)
{
    int i;
    for (i = 0; i < p->n_msgs; i++) {
        if (p->msgs[i].id == id) {
            return i;
        }
    }
    return -1;
}

int profile_joint(const struct profile *p, const char *short_name)
{
    int j;
    for (j = 0; j < p->n_joints; j++) {
        if (strcmp(p->joint_names[j], short_name) == 0) {
            return j;
        }
    }
    return -1;
}

int profile_due(const struct profile *p, int i, uint32_t k)
{
    return k % p->msgs[i].period == p->msgs[i].phase;
}
