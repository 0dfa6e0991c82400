// _basilisk_outputs: the spacecraft node's route_out, compiled (src/blacklion/nodes/basilisk,
// README "Cost per tick").
//
// Theory of operation. Each tick the spacecraft node publishes Basilisk's outputs as six or
// more blacklion.sim.v1 messages. In Python that is some thirty SWIG getter calls, each
// building Python floats and lists, then protobuf fields set one by one and serialized: about
// 50 us of the node's tick, on the critical path (the early publish). Basilisk's readers hand
// out live views of the source messages' payloads (SpacecraftModel.hold_views checks it), so
// the payload structs stay where they are for the run: this module takes their addresses once
// and, per tick, reads the structs in place (declarations from Basilisk's own headers,
// cpp/tools/fetch_bsk_headers.py, for the installed bsk version), fills the messages with the
// generated C++ classes of proto/blacklion/sim/v1/spacecraft.proto and serializes them.
//
// It computes what router.py's Python path computes, in the same floating-point operations
// in the same order (no FMA contraction: -ffp-contract=off), so the bytes are the same; the
// node compares both on its first tick and keeps Python if they differ. What only a reader
// knows (isWritten, timeWritten: the message header behind the reader) is passed in per tick.
#include <array>
#include <cstdint>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <string>
#include <vector>

#include "architecture/msgPayloadDefC/BodyHeadingMsgPayload.h"
#include "architecture/msgPayloadDefC/BoreAngleMsgPayload.h"
#include "architecture/msgPayloadDefC/CSSRawDataMsgPayload.h"
#include "architecture/msgPayloadDefC/IMUSensorMsgPayload.h"
#include "architecture/msgPayloadDefC/RWConfigLogMsgPayload.h"
#include "architecture/msgPayloadDefC/RWSpeedMsgPayload.h"
#include "architecture/msgPayloadDefC/SCStatesMsgPayload.h"
#include "architecture/msgPayloadDefC/STSensorMsgPayload.h"
#include "blacklion/sim/v1/spacecraft.pb.h"

namespace py = pybind11;
namespace pb = blacklion::sim::v1;

namespace {

template <class T>
const T* at(std::uintptr_t address) {
    if (!address) throw std::invalid_argument("a payload address is 0");
    return reinterpret_cast<const T*>(address);
}

void set3(pb::Vector3* v, const double* x) {
    v->set_x(x[0]);
    v->set_y(x[1]);
    v->set_z(x[2]);
}

// One star tracker head: its output, its sun-angle calculator, and its mounting.
struct Head {
    std::string name;
    std::array<double, 4> q_bc;  // Euler parameters of [BC], scalar first
    const STSensorMsgPayload* st;
    const BoreAngleMsgPayload* bore;
    double sun_exclusion_rad;
};

class Outputs {
  public:
    // Addresses (int(view.this)) of the held payload views, as SpacecraftModel reads them.
    Outputs(std::uintptr_t state, std::uintptr_t speeds, std::vector<std::uintptr_t> wheels,
            std::uintptr_t sun, std::uintptr_t imu,
            std::vector<std::tuple<std::string, std::array<double, 4>, std::uintptr_t,
                                   std::uintptr_t, double>>
                heads,
            std::vector<std::uintptr_t> css, std::int64_t start_ns)
        : state_(at<SCStatesMsgPayload>(state)),
          speeds_(at<RWSpeedMsgPayload>(speeds)),
          sun_(at<BodyHeadingMsgPayload>(sun)),
          imu_(at<IMUSensorMsgPayload>(imu)),
          start_ns_(start_ns) {
        if (wheels.size() > MAX_EFF_CNT)
            throw std::invalid_argument("more wheels than Basilisk has");
        for (auto w : wheels)
            wheels_.push_back(at<RWConfigLogMsgPayload>(w));
        for (auto& [name, q_bc, st, bore, excl] : heads)
            heads_.push_back(
                {name, q_bc, at<STSensorMsgPayload>(st), at<BoreAngleMsgPayload>(bore), excl});
        for (auto c : css)
            css_.push_back(at<CSSRawDataMsgPayload>(c));
        heads_msg_.resize(heads_.size());
        for (std::size_t i = 0; i < heads_.size(); ++i)
            heads_msg_[i].set_head(heads_[i].name);
    }

    // The messages of router.py's _out order (truth, rw, sun, imu, each head, css if any),
    // serialized. imu_valid / imu_time_ns: the IMU reader's isWritten() (false at Basilisk
    // time 0) and timeWritten(); st_written: each head reader's isWritten().
    std::vector<py::bytes> fill(std::int64_t t_ns, bool imu_valid, std::uint64_t imu_time_ns,
                                const std::vector<bool>& st_written) {
        if (st_written.size() != heads_.size())
            throw std::invalid_argument("one isWritten per star tracker head");
        std::vector<py::bytes> out;
        out.reserve(5 + heads_.size());
        truth_.set_sim_time_ns(t_ns);
        set3(truth_.mutable_sigma_bn(), state_->sigma_BN);
        set3(truth_.mutable_omega_bn_b_rad_s(), state_->omega_BN_B);
        set3(truth_.mutable_r_bn_n_m(), state_->r_BN_N);
        set3(truth_.mutable_v_bn_n_m_s(), state_->v_BN_N);
        out.push_back(bytes(truth_));

        rw_.set_sim_time_ns(t_ns);
        rw_.clear_speed_rad_s();
        rw_.clear_motor_torque_n_m();
        for (std::size_t i = 0; i < wheels_.size(); ++i) {
            rw_.add_speed_rad_s(speeds_->wheelSpeeds[i]);
            rw_.add_motor_torque_n_m(wheels_[i]->u_current);
        }
        out.push_back(bytes(rw_));

        sun_msg_.set_sim_time_ns(t_ns);
        set3(sun_msg_.mutable_sun_b(), sun_->rHat_XB_B);
        out.push_back(bytes(sun_msg_));

        imu_msg_.set_time_tag_ns(imu_valid ? static_cast<std::int64_t>(imu_time_ns) + start_ns_
                                           : 0);
        imu_msg_.set_valid(imu_valid);
        set3(imu_msg_.mutable_omega_pn_p_rad_s(), imu_->AngVelPlatform);
        set3(imu_msg_.mutable_delta_angle_p_rad(), imu_->DRFramePlatform);
        out.push_back(bytes(imu_msg_));

        for (std::size_t i = 0; i < heads_.size(); ++i) {
            const Head& h = heads_[i];
            pb::StarTrackerMeasurement& m = heads_msg_[i];
            const double* q = h.st->qInrtl2Case;
            const double sun_angle = h.bore->missAngle;
            const bool written = st_written[i];
            m.set_time_tag_ns(static_cast<std::int64_t>(h.st->timeTag) + start_ns_);
            m.set_valid(written && sun_angle > h.sun_exclusion_rad);
            m.set_sun_angle_rad(sun_angle);
            pb::Quaternion* mq = m.mutable_q_cn();
            mq->set_q0(q[0]);
            mq->set_q1(q[1]);
            mq->set_q2(q[2]);
            mq->set_q3(q[3]);
            double sigma[3] = {0.0, 0.0, 0.0};
            if (written) body_mrp(h.q_bc.data(), q, sigma);
            set3(m.mutable_sigma_bn(), sigma);
            out.push_back(bytes(m));
        }

        if (!css_.empty()) {
            css_msg_.set_sim_time_ns(t_ns);
            css_msg_.clear_value();
            for (const auto* c : css_)
                css_msg_.add_value(c->OutputData);
            out.push_back(bytes(css_msg_));
        }
        return out;
    }

  private:
    static py::bytes bytes(const google::protobuf::Message& m) {
        std::string s;
        m.SerializeToString(&s);  // no map fields: the same bytes as deterministic=True
        return py::bytes(s);
    }

    // sim.py: ep_to_mrp(ep_multiply(q_bc, q)), operation for operation.
    static void body_mrp(const double* b2, const double* b1, double* sigma) {
        const double q0 = b2[0] * b1[0] - b2[1] * b1[1] - b2[2] * b1[2] - b2[3] * b1[3];
        const double q1 = b2[1] * b1[0] + b2[0] * b1[1] + b2[3] * b1[2] - b2[2] * b1[3];
        const double q2 = b2[2] * b1[0] - b2[3] * b1[1] + b2[0] * b1[2] + b2[1] * b1[3];
        const double q3 = b2[3] * b1[0] + b2[2] * b1[1] - b2[1] * b1[2] + b2[0] * b1[3];
        if (q0 >= 0) {
            sigma[0] = q1 / (1 + q0);
            sigma[1] = q2 / (1 + q0);
            sigma[2] = q3 / (1 + q0);
        } else {
            sigma[0] = -q1 / (1 - q0);
            sigma[1] = -q2 / (1 - q0);
            sigma[2] = -q3 / (1 - q0);
        }
    }

    const SCStatesMsgPayload* state_;
    const RWSpeedMsgPayload* speeds_;
    std::vector<const RWConfigLogMsgPayload*> wheels_;
    const BodyHeadingMsgPayload* sun_;
    const IMUSensorMsgPayload* imu_;
    std::vector<Head> heads_;
    std::vector<const CSSRawDataMsgPayload*> css_;
    std::int64_t start_ns_;
    // kept and refilled each tick, as router.py keeps its Python messages
    pb::SpacecraftTruth truth_;
    pb::WheelState rw_;
    pb::SunVector sun_msg_;
    pb::RateMeasurement imu_msg_;
    std::vector<pb::StarTrackerMeasurement> heads_msg_;
    pb::CoarseSunSensors css_msg_;
};

}  // namespace

PYBIND11_MODULE(_basilisk_outputs, m) {
    m.doc() = "The spacecraft node's route_out, compiled (see the file's header).";
    py::class_<Outputs>(m, "Outputs",
                        "Basilisk's held payload structs, read in place into serialized "
                        "blacklion.sim.v1 messages.")
        .def(py::init<std::uintptr_t, std::uintptr_t, std::vector<std::uintptr_t>, std::uintptr_t,
                      std::uintptr_t,
                      std::vector<std::tuple<std::string, std::array<double, 4>, std::uintptr_t,
                                             std::uintptr_t, double>>,
                      std::vector<std::uintptr_t>, std::int64_t>(),
             py::arg("state"), py::arg("speeds"), py::arg("wheels"), py::arg("sun"), py::arg("imu"),
             py::arg("heads"), py::arg("css"), py::arg("start_ns"))
        .def("fill", &Outputs::fill, py::arg("t_ns"), py::arg("imu_valid"), py::arg("imu_time_ns"),
             py::arg("st_written"), "The tick's messages, serialized, in the router's order.");
    m.def(
        "basilisk_version", [] { return std::string(BLACKLION_BSK_VERSION); },
        "The bsk version whose headers this was built with.");
}
