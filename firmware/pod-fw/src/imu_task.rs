//! placeholder while the driver lands
use embassy_rp::i2c::{Async, I2c};
use embassy_rp::peripherals::I2C0;
/// bus
pub type ImuBus = I2c<'static, I2C0, Async>;
#[embassy_executor::task]
pub async fn imu_task(_bus: ImuBus) {}
